//! Metrics of DESIGN §9: trajectory (ATE after Sim(3)/SE(3) Umeyama alignment, rotation
//! error, RPE), map reprojection, image similarity. Degenerate inputs are errors, never NaN.
pub mod images;
pub mod mesh;
pub mod point_depth;
pub mod reprojection;
pub mod trajectory;

#[derive(Clone, Debug, thiserror::Error, PartialEq)]
pub enum MetricError {
    #[error("{what}: needs at least {needed}, got {got}")]
    TooFew {
        what: &'static str,
        needed: usize,
        got: usize,
    },
    #[error("{0}")]
    Degenerate(String),
    #[error("{what}: sizes differ ({a} and {b})")]
    SizeMismatch {
        what: &'static str,
        a: String,
        b: String,
    },
}

/// Median, 95th percentile and maximum of a sample.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Summary {
    pub median: f64,
    pub p95: f64,
    pub max: f64,
}

/// The process's peak resident memory (Linux `VmHWM`), where the platform tells it.
pub fn peak_rss_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kib * 1024)
}

impl Summary {
    pub fn of(values: &[f64]) -> Option<Summary> {
        if values.is_empty() {
            return None;
        }
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        let at = |q: f64| sorted[((sorted.len() - 1) as f64 * q).round() as usize];
        Some(Summary {
            median: at(0.5),
            p95: at(0.95),
            max: sorted[sorted.len() - 1],
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary_percentiles() {
        let samples: Vec<f64> = (1..=100).map(f64::from).collect();
        let s = Summary::of(&samples).unwrap();
        assert_eq!((s.median, s.p95, s.max), (51.0, 95.0, 100.0));
        assert_eq!(Summary::of(&[]).unwrap_or_default().max, 0.0);
    }
}
