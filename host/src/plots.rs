//! Small SVG plots for the reports: a top-down trajectory, an error over time, bars.

fn escape(text: &str) -> String {
    text.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

const W: f64 = 640.0;
const H: f64 = 400.0;
const M: f64 = 50.0;

fn frame(title: &str, body: &str) -> String {
    format!(
        "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"{W}\" height=\"{H}\" viewBox=\"0 0 {W} {H}\" font-family=\"sans-serif\" font-size=\"12\">\n\
         <rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n<text x=\"{}\" y=\"20\" text-anchor=\"middle\" font-size=\"14\">{}</text>\n{body}</svg>\n",
        W / 2.0,
        escape(title)
    )
}

fn polyline(points: &[(f64, f64)], colour: &str) -> String {
    let coords: Vec<String> = points
        .iter()
        .map(|(x, y)| format!("{x:.2},{y:.2}"))
        .collect();
    format!(
        "<polyline fill=\"none\" stroke=\"{colour}\" stroke-width=\"1.5\" points=\"{}\"/>\n",
        coords.join(" ")
    )
}

/// Top-down (x–y) view of trajectories, each `(label, colour, positions)`, on one scale.
pub fn top_down(title: &str, series: &[(&str, &str, Vec<[f64; 3]>)]) -> String {
    let all: Vec<&[f64; 3]> = series.iter().flat_map(|(_, _, p)| p.iter()).collect();
    if all.is_empty() {
        return frame(
            title,
            "<text x=\"320\" y=\"200\" text-anchor=\"middle\">no poses</text>\n",
        );
    }
    let (min_x, max_x) = all
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p[0]), b.max(p[0]))
        });
    let (min_y, max_y) = all
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| {
            (a.min(p[1]), b.max(p[1]))
        });
    let span = (max_x - min_x).max(max_y - min_y).max(1e-9);
    let scale = (H - 2.0 * M).min(W - 2.0 * M) / span;
    let to_screen = |p: &[f64; 3]| (M + (p[0] - min_x) * scale, H - M - (p[1] - min_y) * scale);
    let mut body = String::new();
    for (k, (label, colour, positions)) in series.iter().enumerate() {
        body += &polyline(&positions.iter().map(to_screen).collect::<Vec<_>>(), colour);
        body += &format!(
            "<text x=\"{}\" y=\"{}\" fill=\"{colour}\">{}</text>\n",
            W - 150.0,
            40.0 + 16.0 * k as f64,
            escape(label)
        );
    }
    body += &format!(
        "<text x=\"{M}\" y=\"{}\">{:.3} m across</text>\n",
        H - 15.0,
        span
    );
    frame(title, &body)
}

/// A value over time, e.g. the position error per frame.
pub fn over_time(title: &str, unit: &str, samples: &[(f64, f64)]) -> String {
    if samples.is_empty() {
        return frame(
            title,
            "<text x=\"320\" y=\"200\" text-anchor=\"middle\">no samples</text>\n",
        );
    }
    let (t0, t1) = (
        samples[0].0,
        samples[samples.len() - 1].0.max(samples[0].0 + 1e-9),
    );
    let top = samples
        .iter()
        .map(|s| s.1)
        .fold(0.0f64, f64::max)
        .max(1e-12);
    let points: Vec<(f64, f64)> = samples
        .iter()
        .map(|(t, v)| {
            (
                M + (t - t0) / (t1 - t0) * (W - 2.0 * M),
                H - M - v / top * (H - 2.0 * M),
            )
        })
        .collect();
    let mut body = polyline(&points, "#c0392b");
    body += &format!(
        "<line x1=\"{M}\" y1=\"{}\" x2=\"{}\" y2=\"{}\" stroke=\"black\"/>\n",
        H - M,
        W - M,
        H - M
    );
    body += &format!(
        "<text x=\"{M}\" y=\"{}\">max {:.4} {}</text>\n",
        M - 8.0,
        top,
        escape(unit)
    );
    body += &format!(
        "<text x=\"{}\" y=\"{}\" text-anchor=\"end\">{:.1} s</text>\n",
        W - M,
        H - M + 16.0,
        t1 - t0
    );
    frame(title, &body)
}

/// Bars of `(label, value, reference)`; the reference is drawn as a tick, missing values as gaps.
pub fn bar_chart(title: &str, bars: &[(String, Option<f64>, Option<f64>)]) -> String {
    let top = bars
        .iter()
        .flat_map(|(_, v, r)| [*v, *r])
        .flatten()
        .fold(0.0f64, f64::max)
        .max(1e-12);
    let width = (W - 2.0 * M) / bars.len().max(1) as f64;
    let mut body = String::new();
    for (k, (label, value, reference)) in bars.iter().enumerate() {
        let x = M + k as f64 * width;
        if let Some(v) = value {
            let h = v / top * (H - 2.0 * M);
            body += &format!("<rect x=\"{:.1}\" y=\"{:.1}\" width=\"{:.1}\" height=\"{:.1}\" fill=\"#2e86c1\"/>\n", x + 4.0, H - M - h, width - 8.0, h);
            body += &format!(
                "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\">{v:.4}</text>\n",
                x + width / 2.0,
                H - M - h - 4.0
            );
        }
        if let Some(r) = reference {
            let y = H - M - r / top * (H - 2.0 * M);
            body += &format!("<line x1=\"{:.1}\" y1=\"{y:.1}\" x2=\"{:.1}\" y2=\"{y:.1}\" stroke=\"#e67e22\" stroke-width=\"2\"/>\n", x + 2.0, x + width - 2.0);
        }
        body += &format!(
            "<text x=\"{:.1}\" y=\"{:.1}\" text-anchor=\"middle\" font-size=\"10\">{}</text>\n",
            x + width / 2.0,
            H - M + 14.0,
            escape(label)
        );
    }
    frame(title, &body)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plots_are_svg_and_escape_labels() {
        let svg = bar_chart(
            "a<b",
            &[
                ("x&y".into(), Some(1.0), Some(2.0)),
                ("none".into(), None, None),
            ],
        );
        assert!(svg.starts_with("<svg") && svg.contains("a&lt;b") && svg.contains("x&amp;y"));
        let svg = top_down(
            "t",
            &[("truth", "black", vec![[0.0, 0.0, 0.0], [1.0, 1.0, 0.0]])],
        );
        assert!(svg.contains("<polyline"));
        assert!(over_time("e", "m", &[]).contains("no samples"));
    }
}
