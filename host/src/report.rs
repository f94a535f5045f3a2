//! The run report: `report.json` for machines (format `remar-report/1`) and `report.md` for
//! a person.
use remar_core::{
    filters::FilterStep,
    metrics::{mesh::PointErrors, trajectory::TrajectoryErrors, Summary},
};
use serde::Serialize;

pub const FORMAT: &str = "remar-report/1";

#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub format: &'static str,
    pub dataset: DatasetSection,
    pub pipeline: PipelineSection,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub slam: Option<SlamSection>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub trajectory: Option<TrajectoryErrors>,
    /// The same errors over the map's keyframes as the map ends, after its last bundle
    /// adjustment (`trajectory` is each frame as it was tracked).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub keyframe_trajectory: Option<TrajectoryErrors>,
    /// The same errors over every tracked frame moved with its keyframes to where the map
    /// ends (`trajectory-final.tum`; see `final_trajectory`): the per-frame trajectory that
    /// ORB-SLAM and DSO hand TUM's benchmark.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub final_trajectory: Option<TrajectoryErrors>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub mesh: Option<MeshSection>,
    /// With `pipeline.measure_update`: an update against the full build.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reconstruction_update: Option<UpdateSection>,
    /// The IBR stage on frames that are not keyframes.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub ibr: Option<IbrSection>,
    /// What each point filter removed, in chain order (empty when no reconstruction ran).
    pub filters: Vec<FilterStep>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub overlay: Option<OverlaySection>,
    pub bytes: BytesSection,
    pub stages_ms: StagesMs,
    pub peak_rss_bytes: Option<u64>,
    /// Stages that did not run, and why.
    pub skipped: Vec<StageNote>,
    pub errors: Vec<StageNote>,
}

#[derive(Clone, Debug, Serialize)]
pub struct DatasetSection {
    pub kind: String,
    pub path: String,
    /// Frames read.
    pub frames: usize,
    pub width: u32,
    pub height: u32,
    pub ground_truth_frames: usize,
    pub camera: serde_json::Value,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct PipelineSection {
    pub slam: Option<String>,
    pub reconstruction: Option<String>,
    pub ibr: Option<String>,
    pub display: Option<String>,
}

#[derive(Clone, Debug, Serialize)]
pub struct SlamSection {
    pub frames: usize,
    pub frames_tracked: usize,
    pub tracked_fraction: f64,
    pub initialised_at_frame: Option<u64>,
    pub keyframes: usize,
    pub points: usize,
    pub relocalisations: usize,
    pub track_ms: Summary,
    /// Reprojection error of the map's points in their observing keyframes (pixels).
    pub reprojection_px: Option<Summary>,
}

/// The reconstruction's update from the map without its newest points, against the build.
#[derive(Clone, Debug, Serialize)]
pub struct UpdateSection {
    /// Points the update added (the newest 5 % by creation time).
    pub new_points: usize,
    pub update_ms: f64,
    pub rebuild_ms: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct MeshSection {
    pub vertices: usize,
    pub triangles: usize,
    /// Against the dataset's true surface, where it has one (metres of ground truth).
    pub accuracy_median_m: Option<f64>,
    pub accuracy_p90_m: Option<f64>,
    pub completeness: Option<f64>,
    pub tau_m: Option<f64>,
    /// The points the reconstruction was given, against the same true surface: where the
    /// mesh's error comes from the map rather than from the meshing.
    pub input_points: Option<PointErrors>,
    /// The Sim(3) both were measured after, truth_from_map as "scale tx ty tz qx qy qz qw":
    /// what `remar eval mesh --sim3` takes.
    pub truth_from_map: Option<String>,
}

/// Held-out frames rendered at their tracked pose against what the camera saw.
#[derive(Clone, Debug, Serialize)]
pub struct IbrSection {
    pub frames: usize,
    /// Means over the frames, each on the pixels the rendering covers.
    pub psnr_db: Option<f64>,
    pub ssim: Option<f64>,
    /// Mean share of the image the rendering covers.
    pub coverage: f64,
    pub render_ms: Option<Summary>,
    /// Which executor rendered the last frame (`gpu (ADAPTER)`, `cpu (why)`), where the
    /// plugin says.
    pub executor: Option<String>,
    /// Baking the textured model (`model.glb`), where the plugin bakes.
    pub bake_ms: Option<f64>,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct OverlaySection {
    pub elements: usize,
    /// Anchors drawn with the tracked pose against the ground-truth pose (pixels).
    pub reprojection_px: Option<Summary>,
    /// How far that error moves from one evaluated frame to the next (pixels).
    pub jitter_px: Option<Summary>,
    /// Elements drawn with the tracked pose against the parts they stand for (the dataset's
    /// reference elements of the same id) drawn with the true pose: placement and tracking
    /// errors together, what the person on site sees (pixels).
    pub part_px: Option<Summary>,
    /// Anchors drawn with the tracked pose against the true image track of the scene point
    /// each one covers in the first keyframe that sees it: that point's depth from a plane
    /// sweep over frames with ground truth, carried by the true poses (pixels). Neither the trajectory's
    /// alignment nor a depth sensor enters, so a nearly pure rotation, whose Sim(3) is
    /// poorly fixed, is measured by whether an element stays on what it was placed on.
    pub true_track_px: Option<Summary>,
    /// Elements whose covered point the sweep found a depth for (those in `true_track_px`).
    pub true_track_elements: usize,
    /// Frames the display drew over, and its time per frame (ms).
    pub frames_drawn: usize,
    pub draw_ms: Option<Summary>,
    /// Which executor drew the last frame, where the plugin says.
    pub executor: Option<String>,
    /// Elements given a texture cut from the model in this run.
    pub textured: usize,
    /// Animated views of the elements on the model (`model-views/`).
    pub model_views: usize,
}

/// What the session sends: the model (M), the instructions (G), and the video they replace.
#[derive(Clone, Debug, Serialize)]
pub struct BytesSection {
    pub model: Option<u64>,
    pub instructions: Option<u64>,
    pub video_equivalent: u64,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct StagesMs {
    pub dataset: Option<f64>,
    pub slam: Option<f64>,
    pub filters: Option<f64>,
    pub reconstruction: Option<f64>,
    pub ibr: Option<f64>,
    pub display: Option<f64>,
}

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct StageNote {
    pub stage: String,
    pub message: String,
}

pub use remar_core::metrics::peak_rss_bytes;

impl Report {
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_default() + "\n"
    }

    pub fn to_markdown(&self) -> String {
        let mut md = String::from("# remar run report\n\n## Dataset\n\n| | |\n| --- | --- |\n");
        let d = &self.dataset;
        md += &format!("| kind | {} |\n| path | `{}` |\n| frames | {} |\n| size | {}×{} |\n| ground truth | {} frames |\n\n", d.kind, d.path, d.frames, d.width, d.height, d.ground_truth_frames);
        md += "## Pipeline\n\n| stage | plugin |\n| --- | --- |\n";
        let p = &self.pipeline;
        for (stage, plugin) in [
            ("slam", &p.slam),
            ("reconstruction", &p.reconstruction),
            ("ibr", &p.ibr),
            ("display", &p.display),
        ] {
            md += &format!("| {stage} | {} |\n", plugin.as_deref().unwrap_or("—"));
        }
        if let Some(s) = &self.slam {
            md += &format!(
                "\n## SLAM\n\n| | |\n| --- | --- |\n| frames tracked | {} of {} ({:.1} %) |\n| initialised at frame | {} |\n| keyframes | {} |\n| points | {} |\n| relocalisations | {} |\n| tracking ms (median / p95 / max) | {:.2} / {:.2} / {:.2} |\n",
                s.frames_tracked,
                s.frames,
                100.0 * s.tracked_fraction,
                s.initialised_at_frame.map(|f| f.to_string()).unwrap_or_else(|| "never".into()),
                s.keyframes,
                s.points,
                s.relocalisations,
                s.track_ms.median,
                s.track_ms.p95,
                s.track_ms.max
            );
        }
        if let Some(s) = self.slam.as_ref().and_then(|s| s.reprojection_px) {
            md += &format!(
                "| map reprojection px (median / p95 / max) | {:.2} / {:.2} / {:.2} |\n",
                s.median, s.p95, s.max
            );
        }
        if let Some(t) = &self.trajectory {
            md += &format!(
                "\n## Trajectory\n\n| | |\n| --- | --- |\n| alignment | {:?} (scale {:.4}) |\n| ATE RMSE | {:.4} m |\n| ATE of a motionless estimate | {:.4} m |\n| rotation RMSE | {:.3}° |\n| RPE per frame | {:.4} m, {:.3}° |\n| frames evaluated | {} |\n\n![trajectory](trajectory.svg)\n\n![position error](trajectory-error.svg)\n",
                t.alignment, t.scale, t.ate_rmse_m, t.ate_static_m, t.rot_rmse_deg, t.rpe_trans, t.rpe_rot_deg, t.evaluated_frames
            );
        }
        if let Some(t) = &self.keyframe_trajectory {
            md += &format!(
                "\n## Keyframes as the map ends\n\n| | |\n| --- | --- |\n| ATE RMSE | {:.4} m (scale {:.4}) |\n| ATE of a motionless estimate | {:.4} m |\n| rotation RMSE | {:.3}° |\n| keyframes evaluated | {} |\n",
                t.ate_rmse_m, t.scale, t.ate_static_m, t.rot_rmse_deg, t.evaluated_frames
            );
        }
        if let Some(t) = &self.final_trajectory {
            md += &format!(
                "\n## Every frame moved with its keyframes as the map ends\n\n| | |\n| --- | --- |\n| ATE RMSE | {:.4} m (scale {:.4}) |\n| rotation RMSE | {:.3}° |\n| RPE per frame | {:.4} m, {:.3}° |\n| frames evaluated | {} |\n",
                t.ate_rmse_m, t.scale, t.rot_rmse_deg, t.rpe_trans, t.rpe_rot_deg, t.evaluated_frames
            );
        }
        if !self.filters.is_empty() {
            md += "\n## Point filters\n\n| step | removed | added | remaining |\n| --- | --- | --- | --- |\n";
            for step in &self.filters {
                md += &format!(
                    "| {} | {} | {} | {} |\n",
                    step.kind, step.removed, step.added, step.remaining
                );
            }
        }
        if let Some(m) = &self.mesh {
            md += &format!(
                "\n## Mesh\n\n{} vertices, {} triangles\n",
                m.vertices, m.triangles
            );
            if let (Some(median), Some(p90), Some(completeness), Some(tau)) = (
                m.accuracy_median_m,
                m.accuracy_p90_m,
                m.completeness,
                m.tau_m,
            ) {
                md += &format!("\naccuracy median {median:.4} m, p90 {p90:.4} m; completeness {:.1} % at τ = {tau} m\n", 100.0 * completeness);
            }
            if let (Some(points), Some(tau)) = (&m.input_points, m.tau_m) {
                md += &format!(
                    "\nthe {} points it was built from, against the true surface: median {:.4} m, p90 {:.4} m; {:.1} % within τ = {tau} m\n",
                    points.points,
                    points.median_m,
                    points.p90_m,
                    100.0 * points.within_tau
                );
            }
        }
        if let Some(u) = &self.reconstruction_update {
            md += &format!(
                "\nupdate adding the newest {} points: {:.0} ms against {:.0} ms for the build ({:.0} %)\n",
                u.new_points,
                u.update_ms,
                u.rebuild_ms,
                100.0 * u.update_ms / u.rebuild_ms
            );
        }
        if let Some(i) = &self.ibr {
            md += &format!(
                "\n## Image-based rendering\n\n{} frames that are not keyframes, rendered at their tracked pose: coverage {:.1} %",
                i.frames,
                100.0 * i.coverage
            );
            if let (Some(p), Some(s)) = (i.psnr_db, i.ssim) {
                md += &format!("; PSNR {p:.2} dB, SSIM {s:.4} on covered pixels");
            }
            if let Some(r) = i.render_ms {
                md += &format!("; render ms median {:.1}, max {:.1}", r.median, r.max);
            }
            if let Some(e) = &i.executor {
                md += &format!(" on `{e}`");
            }
            if let Some(b) = i.bake_ms {
                md += &format!("; baked `model.glb` in {b:.0} ms");
            }
            md += "\n";
        }
        if let Some(o) = &self.overlay {
            md += &format!("\n## Overlay\n\n{} elements", o.elements);
            if let Some(r) = o.reprojection_px {
                md += &format!("; anchor reprojection against ground truth: median {:.2} px, p95 {:.2} px, max {:.2} px", r.median, r.p95, r.max);
            }
            if let Some(p) = o.part_px {
                md += &format!(
                    "; drawn against the parts they stand for: median {:.2} px, p95 {:.2} px",
                    p.median, p.p95
                );
            }
            if let Some(j) = o.jitter_px {
                md += &format!(
                    "; frame-to-frame jitter median {:.2} px, p95 {:.2} px",
                    j.median, j.p95
                );
            }
            if let Some(k) = o.true_track_px {
                md += &format!(
                    "; against the true track of what {} of them cover in the first keyframe that sees them: median {:.2} px, p95 {:.2} px",
                    o.true_track_elements, k.median, k.p95
                );
            }
            if o.frames_drawn > 0 {
                md += &format!(
                    "; drawn over {} frames (`overlay/`, preview `overlay-preview.png`)",
                    o.frames_drawn
                );
                if let Some(d) = o.draw_ms {
                    md += &format!(" at median {:.2} ms, p95 {:.2} ms a frame", d.median, d.p95);
                }
                if let Some(e) = &o.executor {
                    md += &format!(" on `{e}`");
                }
            }
            if o.textured > 0 {
                md += &format!("; {} textured from the model", o.textured);
            }
            if o.model_views > 0 {
                md += &format!("; {} views on the model (`model-views/`)", o.model_views);
            }
            md += "\n";
        }
        let b = &self.bytes;
        let kb = |v: Option<u64>| {
            v.map(|v| format!("{:.1} kB", v as f64 / 1000.0))
                .unwrap_or_else(|| "—".into())
        };
        md += &format!(
            "\n## Bytes\n\n| | |\n| --- | --- |\n| model (M) | {} |\n| instructions (G) | {} |\n| the same sequence as 1 Mbit/s video | {:.1} kB |\n",
            kb(b.model),
            kb(b.instructions),
            b.video_equivalent as f64 / 1000.0
        );
        md += "\n## Cost\n\n| stage | ms |\n| --- | --- |\n";
        let t = &self.stages_ms;
        for (stage, ms) in [
            ("dataset", t.dataset),
            ("slam", t.slam),
            ("filters", t.filters),
            ("reconstruction", t.reconstruction),
            ("ibr", t.ibr),
            ("display", t.display),
        ] {
            if let Some(ms) = ms {
                md += &format!("| {stage} | {ms:.1} |\n");
            }
        }
        if let Some(rss) = self.peak_rss_bytes {
            md += &format!("\nPeak memory: {:.1} MiB\n", rss as f64 / (1024.0 * 1024.0));
        }
        if !self.skipped.is_empty() {
            md += "\n## Skipped\n\n";
            for note in &self.skipped {
                md += &format!("- {}: {}\n", note.stage, note.message);
            }
        }
        md += "\n## Errors\n\n";
        if self.errors.is_empty() {
            md += "None.\n";
        }
        for note in &self.errors {
            md += &format!("- **{}**: {}\n", note.stage, note.message);
        }
        md
    }
}
