//! Which old rays may cross the re-triangulated region: a coarse voxel grid marks the
//! region's bounding boxes, grown by one cell, and a ray is tested at half-cell steps, so no
//! ray through the region is missed (some that pass near it are walked needlessly).
use remar_core::delaunay::Delaunay3;

pub struct DirtyRegion {
    min: [f64; 3],
    cell: f64,
    size: [usize; 3],
    /// Per cell, a changed tetrahedron near it (u32::MAX where none: the cell is clear).
    near_tet: Vec<u32>,
}

/// Where a segment meets the region: distances from its start to walk between, and a
/// tetrahedron near the first of them.
#[derive(Clone, Copy, Debug)]
pub struct Touch {
    pub from: f64,
    pub to: f64,
    pub hint: u32,
}

const CELLS_PER_AXIS: f64 = 96.0;

impl DirtyRegion {
    pub fn new<'a>(
        delaunay: &'a Delaunay3,
        changed: &[bool],
        centres: impl Iterator<Item = &'a [f64; 3]>,
    ) -> Self {
        let mut min = [f64::INFINITY; 3];
        let mut max = [f64::NEG_INFINITY; 3];
        for p in delaunay.points().iter().chain(centres) {
            for k in 0..3 {
                min[k] = min[k].min(p[k]);
                max[k] = max[k].max(p[k]);
            }
        }
        let extent = (0..3).map(|k| max[k] - min[k]).fold(0.0, f64::max);
        let cell = (extent / CELLS_PER_AXIS).max(f64::MIN_POSITIVE);
        let size = [0, 1, 2].map(|k| ((max[k] - min[k]) / cell) as usize + 3);
        let mut region = DirtyRegion {
            min: [0, 1, 2].map(|k| min[k] - cell),
            cell,
            size,
            near_tet: vec![u32::MAX; size[0] * size[1] * size[2]],
        };
        let tets = delaunay.slots();
        for (t, _) in changed.iter().enumerate().filter(|(_, c)| **c) {
            let tet = &tets[t];
            if tet.is_infinite() {
                continue;
            }
            let mut low = [usize::MAX; 3];
            let mut high = [0usize; 3];
            for &v in &tet.vertices {
                let c = region.cell_of(&delaunay.points()[v as usize]);
                for k in 0..3 {
                    low[k] = low[k].min(c[k].saturating_sub(1));
                    high[k] = high[k].max((c[k] + 1).min(size[k] - 1));
                }
            }
            for z in low[2]..=high[2] {
                for y in low[1]..=high[1] {
                    for x in low[0]..=high[0] {
                        let cell = &mut region.near_tet[(z * size[1] + y) * size[0] + x];
                        if *cell == u32::MAX {
                            *cell = t as u32;
                        }
                    }
                }
            }
        }
        region
    }

    fn cell_of(&self, p: &[f64; 3]) -> [usize; 3] {
        [0, 1, 2]
            .map(|k| (((p[k] - self.min[k]) / self.cell).max(0.0) as usize).min(self.size[k] - 1))
    }

    fn near_tet(&self, p: &[f64; 3]) -> u32 {
        let c = self.cell_of(p);
        self.near_tet[(c[2] * self.size[1] + c[1]) * self.size[0] + c[0]]
    }

    /// None when the segment from `a` to `b` stays clear of the region; else the stretch of
    /// it (from a sample before the first marked one to one after the last) that may cross
    /// it.
    pub fn touch(&self, a: &[f64; 3], b: &[f64; 3]) -> Option<Touch> {
        let length = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt();
        let steps = (2.0 * length / self.cell).ceil() as usize + 1;
        let at = |s: usize| {
            let t = s as f64 / steps as f64;
            [
                a[0] + t * (b[0] - a[0]),
                a[1] + t * (b[1] - a[1]),
                a[2] + t * (b[2] - a[2]),
            ]
        };
        let mut first = None;
        let mut last = 0;
        let mut hint = u32::MAX;
        for s in 0..=steps {
            let tet = self.near_tet(&at(s));
            if tet != u32::MAX {
                if first.is_none() {
                    first = Some(s);
                    hint = tet;
                }
                last = s;
            }
        }
        let first = first?;
        let distance = |s: usize| length * s as f64 / steps as f64;
        Some(Touch {
            from: distance(first.saturating_sub(1)),
            to: distance((last + 1).min(steps)),
            hint,
        })
    }
}
