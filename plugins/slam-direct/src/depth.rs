//! A keyframe's semi-dense inverse-depth map: one Gaussian per pixel with enough
//! gradient, refined by small-baseline stereo along the epipolar line, fused, regularised,
//! and handed on to the next keyframe (Engel, Schöps & Cremers 2013/2014).
use rayon::prelude::*;
use remar_core::{
    nalgebra::{Isometry3, Vector2, Vector3},
    rng::Pcg32,
};

use crate::{frame::Level, options::Options};

#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct DepthPixel {
    /// The fused estimate (inverse depth, keyframe units) and its variance.
    pub idepth: f32,
    pub var: f32,
    /// The regularised estimate, which tracking and the snapshot use.
    pub smoothed: f32,
    pub validity: f32,
    /// Stereo matches that agreed with the estimate.
    pub observations: u16,
    pub valid: bool,
}

#[derive(Clone, Debug, PartialEq)]
pub struct DepthMap {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<DepthPixel>,
}

/// What one stereo pass did, for the log and the benchmark.
#[derive(Clone, Copy, Debug, Default)]
pub struct StereoStats {
    pub searched: usize,
    pub created: usize,
    pub fused: usize,
    pub conflicts: usize,
    pub failed: usize,
}

/// Samples along the epipolar line, at this spacing (pixels), for the SSD.
const SAMPLES: usize = 5;
/// Pixels closer than this to the border get no depth (the search and its samples).
pub const BORDER: usize = 4;
/// Nearest depth a new pixel's search considers (keyframe units; the paper's code).
const MIN_DEPTH: f64 = 0.05;
/// A propagated pixel must match the new keyframe's intensity: squared difference below
/// this constant plus a share of the squared gradient (the paper's code).
const PROPAGATE_MAX_DIFF_CONSTANT: f32 = 40.0 * 40.0;
const PROPAGATE_MAX_DIFF_GRADIENT: f32 = 0.5 * 0.5;

impl DepthMap {
    pub fn empty(width: usize, height: usize) -> Self {
        DepthMap {
            width,
            height,
            pixels: vec![DepthPixel::default(); width * height],
        }
    }

    /// The first keyframe: random inverse depths in [0.5, 1.5] with a large variance on
    /// every pixel with gradient.
    pub fn random(level: &Level, options: &Options) -> Self {
        let mut map = DepthMap::empty(level.width, level.height);
        let mut rng = Pcg32::new(options.seed, 7);
        let min_gradient_sq = (options.min_gradient * options.min_gradient) as f32;
        for y in BORDER..level.height - BORDER {
            for x in BORDER..level.width - BORDER {
                let i = y * level.width + x;
                let [gx, gy] = level.gradient[i];
                let value = 0.5 + rng.uniform() as f32;
                if gx * gx + gy * gy < min_gradient_sq {
                    continue;
                }
                map.pixels[i] = DepthPixel {
                    idepth: value,
                    var: options.init_var as f32,
                    smoothed: value,
                    validity: options.init_validity as f32,
                    observations: 0,
                    valid: true,
                };
            }
        }
        map
    }

    /// A coarse map (pyramid level `level`) spread over the full-resolution pixels with
    /// gradient: each takes its cell's estimate.
    pub fn upsample(&self, level: usize, finest: &Level, options: &Options) -> DepthMap {
        let mut out = DepthMap::empty(finest.width, finest.height);
        let min_gradient_sq = (options.min_gradient * options.min_gradient) as f32;
        let factor = 1usize << level;
        for y in BORDER..finest.height - BORDER {
            for x in BORDER..finest.width - BORDER {
                let (cx, cy) = (x / factor, y / factor);
                if cx >= self.width || cy >= self.height {
                    continue;
                }
                let cell = self.pixels[cy * self.width + cx];
                let i = y * finest.width + x;
                let [gx, gy] = finest.gradient[i];
                if cell.valid && gx * gx + gy * gy >= min_gradient_sq {
                    out.pixels[i] = cell;
                }
            }
        }
        out
    }

    /// This map where it has estimates stereo confirmed `min_observations` times, `other`
    /// elsewhere.
    pub fn overlaid_on(&self, other: &DepthMap, min_observations: u16) -> DepthMap {
        let mut out = other.clone();
        for (o, p) in out.pixels.iter_mut().zip(&self.pixels) {
            if p.valid && p.observations >= min_observations {
                *o = *p;
            }
        }
        out
    }

    pub fn valid_count(&self) -> usize {
        self.pixels.iter().filter(|p| p.valid).count()
    }

    /// Mean of the regularised inverse depths; `None` for an empty map.
    pub fn mean_idepth(&self) -> Option<f64> {
        let (sum, n) = self
            .pixels
            .iter()
            .filter(|p| p.valid)
            .fold((0.0f64, 0usize), |(s, n), p| {
                (s + f64::from(p.smoothed), n + 1)
            });
        (n > 0).then(|| sum / n as f64)
    }

    /// Divides every inverse depth by `factor` (and variances by its square).
    pub fn rescale(&mut self, factor: f64) {
        let f = factor as f32;
        for p in self.pixels.iter_mut().filter(|p| p.valid) {
            p.idepth /= f;
            p.smoothed /= f;
            p.var /= f * f;
        }
    }

    /// Small-baseline stereo of every pixel with gradient against `frame`, seen from
    /// `frame_from_keyframe`; `residual` is the tracker's mean residual, which scales the
    /// geometric error as in the paper's code.
    pub fn observe(
        &mut self,
        keyframe: &Level,
        frame: &Level,
        frame_from_keyframe: &Isometry3<f64>,
        residual: f64,
        options: &Options,
    ) -> StereoStats {
        let width = self.width;
        let height = self.height;
        let geometry = EpipolarGeometry::new(frame_from_keyframe);
        let tracking_factor = 0.25 * (1.0 + residual);
        let geometric_var =
            (options.epipolar_position_var * tracking_factor * tracking_factor) as f32;
        let outcomes: Vec<StereoStats> = self
            .pixels
            .par_chunks_mut(width)
            .enumerate()
            .map(|(y, row)| {
                let mut stats = StereoStats::default();
                if y < BORDER || y >= height - BORDER {
                    return stats;
                }
                for (x, pixel) in row.iter_mut().enumerate().take(width - BORDER).skip(BORDER) {
                    let outcome =
                        geometry.search(keyframe, frame, x, y, pixel, geometric_var, options);
                    apply(pixel, outcome, options, &mut stats);
                }
                stats
            })
            .collect();
        outcomes
            .into_iter()
            .fold(StereoStats::default(), |a, b| StereoStats {
                searched: a.searched + b.searched,
                created: a.created + b.created,
                fused: a.fused + b.fused,
                conflicts: a.conflicts + b.conflicts,
                failed: a.failed + b.failed,
            })
    }

    /// Spatial regularisation: each estimate becomes the inverse-variance weighted mean of
    /// the compatible estimates in its 5×5 neighbourhood; estimates whose neighbourhood
    /// holds too little validity are removed as outliers, and empty pixels with gradient
    /// amid valid ones are filled.
    pub fn regularise(&mut self, keyframe: &Level, options: &Options) {
        let width = self.width;
        let height = self.height;
        let source = self.pixels.clone();
        let min_gradient_sq = (options.min_gradient * options.min_gradient) as f32;
        let distance_var = options.regularisation_distance_var as f32;
        let keep = options.keep_min_validity_sum as f32;
        let create = options.create_min_validity_sum as f32;
        let init_var = options.init_var as f32;
        self.pixels
            .par_chunks_mut(width)
            .enumerate()
            .for_each(|(y, row)| {
                if y < BORDER || y >= height - BORDER {
                    return;
                }
                for x in BORDER..width - BORDER {
                    let i = y * width + x;
                    let centre = source[i];
                    let mut validity_sum = 0.0f32;
                    let mut weighted = 0.0f32;
                    let mut weight_sum = 0.0f32;
                    let mut fill = 0.0f32;
                    for dy in -2i32..=2 {
                        for dx in -2i32..=2 {
                            let n =
                                source[(y as i32 + dy) as usize * width + (x as i32 + dx) as usize];
                            if !n.valid {
                                continue;
                            }
                            validity_sum += n.validity;
                            fill += n.validity * n.idepth;
                            if centre.valid {
                                let diff = n.idepth - centre.idepth;
                                if diff * diff > n.var + centre.var {
                                    continue;
                                }
                                let w = 1.0 / (n.var + distance_var * (dx * dx + dy * dy) as f32);
                                weighted += w * n.idepth;
                                weight_sum += w;
                            }
                        }
                    }
                    let pixel = &mut row[x];
                    if centre.valid {
                        if validity_sum < keep {
                            *pixel = DepthPixel::default();
                        } else if weight_sum > 0.0 {
                            pixel.smoothed = weighted / weight_sum;
                        }
                    } else if validity_sum >= create {
                        let [gx, gy] = keyframe.gradient[i];
                        if gx * gx + gy * gy >= min_gradient_sq {
                            let value = fill / validity_sum;
                            *pixel = DepthPixel {
                                idepth: value,
                                var: init_var,
                                smoothed: value,
                                validity: 0.0,
                                observations: 0,
                                valid: true,
                            };
                        }
                    }
                }
            });
    }

    /// The map a new keyframe starts from: every estimate moved into it, its variance
    /// grown by the inverse depth's change, kept where the new image agrees; collisions
    /// keep the nearer estimate unless the two agree, then they fuse.
    pub fn propagate(
        &self,
        keyframe: &Level,
        new_keyframe: &Level,
        new_from_old: &Isometry3<f64>,
        options: &Options,
    ) -> DepthMap {
        let mut out = DepthMap::empty(new_keyframe.width, new_keyframe.height);
        let k = keyframe.intrinsics;
        let min_gradient_sq = (options.min_gradient * options.min_gradient) as f32;
        for y in 0..self.height {
            for x in 0..self.width {
                let old = self.pixels[y * self.width + x];
                if !old.valid {
                    continue;
                }
                let in_new = new_from_old
                    .transform_point(&(k.ray(x as f64, y as f64) / f64::from(old.idepth)).into())
                    .coords;
                if in_new.z <= 1e-6 {
                    continue;
                }
                let Some((u, v)) = new_keyframe.intrinsics.project(&in_new) else {
                    continue;
                };
                let (ix, iy) = (u.round(), v.round());
                if ix < BORDER as f64
                    || iy < BORDER as f64
                    || ix >= (out.width - BORDER) as f64
                    || iy >= (out.height - BORDER) as f64
                {
                    continue;
                }
                let j = iy as usize * out.width + ix as usize;
                let [gx, gy] = new_keyframe.gradient[j];
                let gradient_sq = gx * gx + gy * gy;
                if gradient_sq < min_gradient_sq {
                    continue;
                }
                let (Some(seen), Some(now)) = (
                    keyframe.intensity_at(x as f64, y as f64),
                    new_keyframe.intensity_at(u, v),
                ) else {
                    continue;
                };
                let diff = seen - now;
                if diff * diff
                    > PROPAGATE_MAX_DIFF_CONSTANT + PROPAGATE_MAX_DIFF_GRADIENT * gradient_sq
                {
                    continue;
                }
                let idepth = (1.0 / in_new.z) as f32;
                let ratio = idepth / old.idepth;
                let var = old.var * ratio.powi(4);
                let moved = DepthPixel {
                    idepth,
                    var,
                    smoothed: idepth,
                    validity: old.validity,
                    observations: old.observations,
                    valid: true,
                };
                let target = &mut out.pixels[j];
                if !target.valid {
                    *target = moved;
                    continue;
                }
                let gap = target.idepth - idepth;
                if gap * gap > target.var + var {
                    // An occlusion: the nearer estimate hides the other.
                    if idepth > target.idepth {
                        *target = moved;
                    }
                    continue;
                }
                let fused = (target.idepth * var + idepth * target.var) / (target.var + var);
                *target = DepthPixel {
                    idepth: fused,
                    var: target.var * var / (target.var + var),
                    smoothed: fused,
                    validity: (target.validity + moved.validity).min(options.validity_max as f32),
                    observations: target.observations.max(moved.observations),
                    valid: true,
                };
            }
        }
        out
    }
}

/// What the search of one pixel found.
enum Outcome {
    /// Not a pixel for stereo with this frame (no gradient, short line, bad angle, out of
    /// the image): the estimate is left as it is.
    Skip,
    /// Searched, no good match: the estimate loses validity.
    Failed,
    /// Searched, several equally good matches (repeated texture): no evidence either way.
    Ambiguous,
    Match {
        idepth: f32,
        var: f32,
    },
}

fn apply(pixel: &mut DepthPixel, outcome: Outcome, options: &Options, stats: &mut StereoStats) {
    match outcome {
        Outcome::Skip => {}
        Outcome::Ambiguous => {
            stats.searched += 1;
            stats.failed += 1;
        }
        Outcome::Failed => {
            stats.searched += 1;
            stats.failed += 1;
            if pixel.valid {
                pixel.validity = (pixel.validity - options.validity_loss as f32).max(0.0);
                pixel.var *= 1.1;
                if f64::from(pixel.var) > options.max_var {
                    *pixel = DepthPixel::default();
                }
            }
        }
        Outcome::Match { idepth, var } => {
            stats.searched += 1;
            // A random start or a filled hole carries no measurement: the first match
            // replaces it.
            if !pixel.valid || pixel.observations == 0 {
                if f64::from(var) <= options.max_var {
                    stats.created += 1;
                    *pixel = DepthPixel {
                        idepth,
                        var,
                        smoothed: idepth,
                        validity: options.validity_start as f32,
                        observations: 1,
                        valid: true,
                    };
                }
                return;
            }
            let prior_var = pixel.var * options.var_growth as f32;
            let diff = idepth - pixel.idepth;
            if diff * diff > var + prior_var {
                stats.conflicts += 1;
                pixel.var = prior_var * options.conflict_var_growth as f32;
                pixel.validity -= options.validity_loss as f32;
                if pixel.validity <= 0.0 || f64::from(pixel.var) > options.max_var {
                    *pixel = DepthPixel::default();
                }
                return;
            }
            stats.fused += 1;
            let fused = (pixel.idepth * var + idepth * prior_var) / (prior_var + var);
            pixel.idepth = fused;
            pixel.var = prior_var * var / (prior_var + var);
            pixel.validity =
                (pixel.validity + options.validity_gain as f32).min(options.validity_max as f32);
            pixel.observations = pixel.observations.saturating_add(1);
        }
    }
}

/// The relative pose in the form the search needs.
struct EpipolarGeometry {
    frame_from_keyframe: Isometry3<f64>,
    /// The frame's centre in the keyframe's coordinates.
    centre_in_keyframe: Vector3<f64>,
}

impl EpipolarGeometry {
    fn new(frame_from_keyframe: &Isometry3<f64>) -> Self {
        EpipolarGeometry {
            frame_from_keyframe: *frame_from_keyframe,
            centre_in_keyframe: frame_from_keyframe.inverse().translation.vector,
        }
    }

    /// The stereo search of keyframe pixel (x, y) along its epipolar line in the frame.
    #[allow(clippy::too_many_arguments)]
    fn search(
        &self,
        keyframe: &Level,
        frame: &Level,
        x: usize,
        y: usize,
        prior: &DepthPixel,
        geometric_var: f32,
        options: &Options,
    ) -> Outcome {
        let i = y * keyframe.width + x;
        let [gx, gy] = keyframe.gradient[i];
        let gradient_sq = f64::from(gx * gx + gy * gy);
        if gradient_sq < options.min_gradient * options.min_gradient {
            return Outcome::Skip;
        }
        let k = keyframe.intrinsics;
        let c = self.centre_in_keyframe;
        // The epipolar line in the keyframe through the pixel.
        let epipolar = Vector2::new(
            c.z * (x as f64 - k.cx) - k.fx * c.x,
            c.z * (y as f64 - k.cy) - k.fy * c.y,
        );
        let length_sq = epipolar.norm_squared();
        if length_sq < options.min_epipolar_length_sq {
            return Outcome::Skip;
        }
        let direction = epipolar / length_sq.sqrt();
        let along = f64::from(gx) * direction.x + f64::from(gy) * direction.y;
        if along * along < options.min_epipolar_gradient_sq
            || along * along / gradient_sq < options.min_epipolar_angle_sq
        {
            return Outcome::Skip;
        }
        // Five samples along the line in the keyframe.
        let mut reference = [0.0f32; SAMPLES];
        for (s, value) in reference.iter_mut().enumerate() {
            let offset = s as f64 - 2.0;
            match keyframe.intensity_at(
                x as f64 + offset * direction.x,
                y as f64 + offset * direction.y,
            ) {
                Some(v) => *value = v,
                None => return Outcome::Skip,
            }
        }
        let (min_idepth, max_idepth, prior_idepth) = if prior.valid {
            let sigma = f64::from(prior.var).sqrt();
            let d = f64::from(prior.idepth);
            ((d - 2.0 * sigma).max(0.0), d + 2.0 * sigma, d)
        } else {
            (0.0, 1.0 / MIN_DEPTH, 1.0)
        };
        let rotation = self.frame_from_keyframe.rotation;
        let t = self.frame_from_keyframe.translation.vector;
        let ray = k.ray(x as f64, y as f64);
        let rotated = rotation * ray;
        let f = frame.intrinsics;
        let at = |d: f64| -> Option<Vector2<f64>> {
            f.project(&(rotated + t * d))
                .map(|(u, v)| Vector2::new(u, v))
        };
        // The far end of the search, then the near end, pulled in where it leaves the
        // camera's front.
        let Some(far) = at(min_idepth) else {
            return Outcome::Skip;
        };
        let mut max_idepth = max_idepth;
        if rotated.z + t.z * max_idepth < 0.05 * rotated.z.abs().max(1e-3) {
            if t.z >= 0.0 {
                return Outcome::Skip;
            }
            max_idepth = (0.05 * rotated.z.abs().max(1e-3) - rotated.z) / t.z;
            if max_idepth <= min_idepth {
                return Outcome::Skip;
            }
        }
        let Some(near) = at(max_idepth) else {
            return Outcome::Skip;
        };
        let mut far = far;
        let line = near - far;
        let mut length = line.norm();
        if length < 1e-9 {
            return Outcome::Skip;
        }
        let unit = line / length;
        // The scale between the two images along the line, and which way it runs.
        let Some(here) = at(prior_idepth) else {
            return Outcome::Skip;
        };
        let next_ray = k.ray(x as f64 + direction.x, y as f64 + direction.y);
        let Some(next) = f
            .project(&(rotation * next_ray + t * prior_idepth))
            .map(|(u, v)| Vector2::new(u, v))
        else {
            return Outcome::Skip;
        };
        let step_vector = next - here;
        let rescale = step_vector.norm();
        if !(0.7..=1.4).contains(&rescale) {
            return Outcome::Skip;
        }
        let sample_step = if step_vector.dot(&unit) >= 0.0 {
            unit * rescale
        } else {
            -unit * rescale
        };
        // Short lines are widened to three pixels, long ones cut to the search limit
        // around the prior (or from the far end, for a new pixel).
        if length < 3.0 {
            let centre = (far + near) * 0.5;
            far = centre - unit * 1.5;
            length = 3.0;
        } else if length > options.max_search_px {
            if prior.valid {
                let along_prior = (here - far).dot(&unit).clamp(0.0, length);
                let start = (along_prior - 0.5 * options.max_search_px)
                    .clamp(0.0, length - options.max_search_px);
                far += unit * start;
            }
            length = options.max_search_px;
        }
        let steps = length.floor() as usize + 1;
        let mut errors = [f32::INFINITY; 64];
        let steps = steps.min(errors.len());
        let mut best = usize::MAX;
        for s in 0..steps {
            let centre = far + unit * s as f64;
            let mut sum = 0.0f32;
            let mut inside = true;
            for (k_index, expected) in reference.iter().enumerate() {
                let p = centre + sample_step * (k_index as f64 - 2.0);
                match frame.intensity_at(p.x, p.y) {
                    Some(v) => {
                        let d = v - expected;
                        sum += d * d;
                    }
                    None => {
                        inside = false;
                        break;
                    }
                }
            }
            if inside {
                errors[s] = sum;
                if best == usize::MAX || sum < errors[best] {
                    best = s;
                }
            }
        }
        if best == usize::MAX {
            return Outcome::Skip;
        }
        let best_error = errors[best];
        let second = errors
            .iter()
            .take(steps)
            .enumerate()
            .filter(|(s, _)| s.abs_diff(best) > 1)
            .map(|(_, e)| *e)
            .fold(f32::INFINITY, f32::min);
        if f64::from(best_error) > options.max_match_ssd {
            return Outcome::Failed;
        }
        if f64::from(second) < options.min_match_uniqueness * f64::from(best_error) {
            return Outcome::Ambiguous;
        }
        // Sub-pixel: the parabola through the best error and its neighbours.
        let mut offset = 0.0;
        if best > 0
            && best + 1 < steps
            && errors[best - 1].is_finite()
            && errors[best + 1].is_finite()
        {
            let (a, b, c) = (
                f64::from(errors[best - 1]),
                f64::from(best_error),
                f64::from(errors[best + 1]),
            );
            let curvature = a - 2.0 * b + c;
            if curvature > 1e-9 {
                offset = (0.5 * (a - c) / curvature).clamp(-0.5, 0.5);
            }
        }
        let matched = far + unit * (best as f64 + offset);
        let Some(idepth) = idepth_at(&f, &rotated, &t, &matched) else {
            return Outcome::Failed;
        };
        let Some(idepth_next) = idepth_at(&f, &rotated, &t, &(matched + unit)) else {
            return Outcome::Failed;
        };
        if !(idepth > 0.0 && idepth.is_finite()) {
            return Outcome::Failed;
        }
        let alpha = (idepth_next - idepth).abs();
        // The paper's two disparity errors: the line's position error seen through the
        // gradient's angle, and the image noise over the gradient along the line.
        let gradient_along_line: f32 = reference.windows(2).map(|w| (w[1] - w[0]).powi(2)).sum();
        let photometric = 4.0 * options.image_noise_var as f32 / (gradient_along_line + 1e-10);
        let cos_sq = (along * along / gradient_sq) as f32;
        let geometric = geometric_var / cos_sq;
        let var = (alpha * alpha) as f32 * (geometric + photometric);
        if !var.is_finite() || var <= 0.0 {
            return Outcome::Failed;
        }
        Outcome::Match {
            idepth: idepth as f32,
            var,
        }
    }
}

/// The inverse depth at which the keyframe ray lands on `pixel` of the frame:
/// `pixel ~ rotated + t·d`, solved on the better conditioned image axis.
fn idepth_at(
    f: &crate::frame::Intrinsics,
    rotated: &Vector3<f64>,
    t: &Vector3<f64>,
    pixel: &Vector2<f64>,
) -> Option<f64> {
    let nx = (pixel.x - f.cx) / f.fx;
    let ny = (pixel.y - f.cy) / f.fy;
    let denominator_x = nx * t.z - t.x;
    let denominator_y = ny * t.z - t.y;
    let d = if denominator_x.abs() >= denominator_y.abs() {
        (rotated.x - nx * rotated.z) / denominator_x
    } else {
        (rotated.y - ny * rotated.z) / denominator_y
    };
    d.is_finite().then_some(d)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::DirectFrame;
    use remar_core::synthetic::{SyntheticOptions, SyntheticSequence};

    /// Sorted |d·z − 1| of the estimates confirmed three times, against true depth z.
    fn relative_errors(map: &DepthMap, truth: &[f32]) -> Vec<f64> {
        let mut errors: Vec<f64> = map
            .pixels
            .iter()
            .zip(truth)
            .filter(|(p, &z)| p.valid && p.observations >= 3 && z > 0.0)
            .map(|(p, &z)| (f64::from(p.smoothed) * f64::from(z) - 1.0).abs())
            .collect();
        errors.sort_by(f64::total_cmp);
        errors
    }

    /// Stereo against true poses, from the random start, converges on the true inverse
    /// depth: the median relative error of the confirmed pixels is small.
    #[test]
    fn stereo_from_random_depth_converges_on_the_truth() {
        let sequence = SyntheticSequence::new(SyntheticOptions {
            frames: 25,
            ..Default::default()
        })
        .unwrap();
        let options = Options::default();
        let render = |i: usize| {
            let frame = sequence.render(i);
            let depth = frame.depth.clone().into_option().unwrap();
            (
                DirectFrame::new(i as u64, 0.0, frame.image, &sequence.camera),
                depth,
            )
        };
        let (keyframe, truth) = render(0);
        let mut map = DepthMap::random(keyframe.finest(), &options);
        let world_from_keyframe = sequence.world_from_camera[0];
        let mut stats = Vec::new();
        for i in 1..25 {
            let (frame, _) = render(i);
            let frame_from_keyframe = sequence.world_from_camera[i].inverse() * world_from_keyframe;
            stats.push(map.observe(
                keyframe.finest(),
                frame.finest(),
                &frame_from_keyframe,
                2.0,
                &options,
            ));
            map.regularise(keyframe.finest(), &options);
        }
        let errors = relative_errors(&map, truth.data());
        let median = errors[errors.len() / 2];
        eprintln!(
            "{} confirmed pixels, median relative error {median:.4}, p90 {:.4}; stats {:?}",
            errors.len(),
            errors[errors.len() * 9 / 10],
            &stats[..3]
        );
        assert!(errors.len() > 20_000, "{} confirmed pixels", errors.len());
        assert!(
            median < 0.02,
            "median relative inverse-depth error {median}"
        );
        // Handed to the last frame as a new keyframe, most estimates survive and stay true.
        let (last, last_truth) = render(24);
        let new_from_old = sequence.world_from_camera[24].inverse() * world_from_keyframe;
        let mut moved = map.propagate(keyframe.finest(), last.finest(), &new_from_old, &options);
        let propagated = moved.valid_count();
        moved.regularise(last.finest(), &options);
        let errors = relative_errors(&moved, last_truth.data());
        let median = errors[errors.len() / 2];
        eprintln!("propagated {propagated}, {} after regularisation, {} confirmed, median error {median:.4}", moved.valid_count(), errors.len());
        assert!(moved.valid_count() as f64 > 0.6 * map.valid_count() as f64);
        assert!(
            median < 0.02,
            "median relative inverse-depth error after propagation {median}"
        );
    }
}
