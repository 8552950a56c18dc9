//! PNG plots of a trial, drawn with plotters into a buffer and encoded with the image crate:
//! the uncertainty of each target through time (the paper's Fig. 3) and a top view of the
//! vehicle's and the targets' paths. Text uses the embedded DejaVu Sans (assets/fonts), so no
//! system font stack is needed.

use std::path::Path;
use std::sync::Once;

use plotters::prelude::*;

use super::harness::Trace;
use crate::config::write_atomically;
use crate::error::{Error, Result};
use crate::scene::Scene;

const FONT: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans.ttf");
const TARGET_COLOURS: [RGBColor; 6] = [
    RGBColor(214, 39, 40),
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(255, 127, 14),
    RGBColor(140, 86, 75),
];

fn register_font() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // The embedded file is a valid TrueType font; a failure would only lose the labels.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

#[cfg(test)]
mod tests {
    use super::simplified;

    /// A ramp, a visit, then the vehicle dwelling at the sensing radius (sigma toggling between
    /// 0 and 0.001, a third of a pixel at the demo's scale): the toggles go, the ramp's ends and
    /// the drop stay, and no dropped point is further than the tolerance from the kept line.
    #[test]
    fn the_sawtooth_below_a_pixel_goes_and_the_shape_stays() {
        let mut v: Vec<f32> = (0..400).map(|k| k as f32 * 0.001).collect();
        v.extend((0..60).map(|k| if k % 2 == 0 { 0.0 } else { 0.001 }));
        v.extend((0..400).map(|k| k as f32 * 0.001));
        let scale = (830.0 / 5000.0, 340.0 / 1.05);
        let kept = simplified(&v, scale, 0.5);
        assert!(kept.len() < 12, "{kept:?}");
        for k in [0, 399, 400, v.len() - 1] {
            assert!(kept.contains(&k), "{k} dropped: {kept:?}");
        }
        for w in kept.windows(2) {
            let (a, b) = (w[0], w[1]);
            for k in a + 1..b {
                let t = (k - a) as f64 / (b - a) as f64;
                let on_line = v[a] as f64 + t * (v[b] - v[a]) as f64;
                assert!(((v[k] as f64 - on_line) * scale.1).abs() <= 0.5 + 1e-9);
            }
        }
        assert_eq!(simplified(&[1.0, 2.0], scale, 0.5), vec![0, 1]);
        assert!(simplified(&[], scale, 0.5).is_empty());
    }
}

fn plot_err(what: &str, e: impl std::fmt::Display) -> Error {
    Error::State(format!("plotting {what}: {e}"))
}

/// Encodes an RGB buffer as PNG, atomically.
fn save_rgb(path: &Path, buf: Vec<u8>, w: u32, h: u32) -> Result<()> {
    let img = image::RgbImage::from_raw(w, h, buf)
        .ok_or_else(|| plot_err("a PNG", "buffer size mismatch"))?;
    write_atomically(path, |tmp| {
        img.save_with_format(tmp, image::ImageFormat::Png)
            .map_err(|e| std::io::Error::other(e.to_string()))
    })
}

/// The indices of the points of the line `(k, values[k])` that Ramer-Douglas-Peucker keeps at
/// `tolerance_px`, with `scale` the pixels per step and per unit of value: every dropped
/// point lies within `tolerance_px` of the simplified line, so the drawing loses nothing a
/// pixel can show. The first and last points are always kept.
pub(crate) fn simplified(values: &[f32], scale: (f64, f64), tolerance_px: f64) -> Vec<usize> {
    let n = values.len();
    if n <= 2 {
        return (0..n).collect();
    }
    let at = |k: usize| (k as f64 * scale.0, values[k] as f64 * scale.1);
    let mut keep = vec![false; n];
    keep[0] = true;
    keep[n - 1] = true;
    let mut spans = vec![(0, n - 1)];
    while let Some((a, b)) = spans.pop() {
        if b <= a + 1 {
            continue;
        }
        let ((xa, ya), (xb, yb)) = (at(a), at(b));
        let (dx, dy) = (xb - xa, yb - ya);
        let len = dx.hypot(dy).max(1e-12);
        let (mut worst, mut worst_d) = (a, -1.0);
        for k in a + 1..b {
            let (x, y) = at(k);
            // Distance from the chord (a, b); NaN values are kept (they are where the line
            // breaks).
            let d = ((x - xa) * dy - (y - ya) * dx).abs() / len;
            let d = if d.is_nan() { f64::INFINITY } else { d };
            if d > worst_d {
                (worst, worst_d) = (k, d);
            }
        }
        if worst_d > tolerance_px {
            keep[worst] = true;
            spans.push((a, worst));
            spans.push((worst, b));
        }
    }
    (0..n).filter(|&k| keep[k]).collect()
}

/// sigma_i against the control step, one line per target.
pub fn uncertainty_png(path: &Path, title: &str, trace: &Trace) -> Result<()> {
    register_font();
    let (w, h) = (900u32, 420u32);
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(title, e))?;
        let steps = trace.sigma.first().map_or(1, |s| s.len().max(1));
        let top = trace
            .sigma
            .iter()
            .flatten()
            .cloned()
            .fold(0.0f32, f32::max)
            .max(1e-3)
            * 1.05;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(55)
            .build_cartesian_2d(0..steps, 0f32..top)
            .map_err(|e| plot_err(title, e))?;
        chart
            .configure_mesh()
            .x_desc("simulation step")
            .y_desc("uncertainty sigma")
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(|e| plot_err(title, e))?;
        // Pixels per step and per unit of sigma, to simplify each line to what the image can
        // show: plotters joins a thick line's segments with miters, and the sawtooth of a
        // vehicle dwelling at the sensing radius (sigma 0, 0.001, 0, ... a third of a pixel
        // high) turns into spikes a tenth of the plot high that are not in the data.
        let (w_px, h_px) = chart.plotting_area().dim_in_pixel();
        let scale = (w_px as f64 / steps as f64, h_px as f64 / top as f64);
        for (i, s) in trace.sigma.iter().enumerate() {
            let colour = TARGET_COLOURS[i % TARGET_COLOURS.len()];
            let kept = simplified(s, scale, 0.5);
            chart
                .draw_series(LineSeries::new(
                    kept.into_iter().map(|k| (k, s[k])),
                    colour.stroke_width(2),
                ))
                .map_err(|e| plot_err(title, e))?
                .label(format!("target {}", i + 1))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
                });
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .position(SeriesLabelPosition::UpperLeft)
            .draw()
            .map_err(|e| plot_err(title, e))?;
        root.present().map_err(|e| plot_err(title, e))?;
    }
    save_rgb(path, buf, w, h)
}

/// Top view: tank, obstacles, target paths (thin) and the vehicle's path (thick, black).
pub fn top_view_png(path: &Path, title: &str, scene: &Scene, trace: &Trace) -> Result<()> {
    register_font();
    let (w, h) = (640u32, 680u32);
    let mut buf = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| plot_err(title, e))?;
        let (hx, hy) = (scene.tank.half_x_m(), scene.tank.half_y_m());
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(35)
            .y_label_area_size(45)
            .build_cartesian_2d(-hx..hx, -hy..hy)
            .map_err(|e| plot_err(title, e))?;
        chart
            .configure_mesh()
            .x_desc("x (m)")
            .y_desc("y (m)")
            .label_style(("sans-serif", 13))
            .draw()
            .map_err(|e| plot_err(title, e))?;
        let grey = RGBColor(120, 120, 120);
        for o in &scene.obstacles {
            let outline: Vec<(f32, f32)> = o.outline(48).iter().map(|p| (p[0], p[1])).collect();
            chart
                .draw_series(std::iter::once(Polygon::new(outline, grey.filled())))
                .map_err(|e| plot_err(title, e))?;
        }
        for (i, path) in trace.targets_xy.iter().enumerate() {
            let colour = TARGET_COLOURS[i % TARGET_COLOURS.len()];
            chart
                .draw_series(LineSeries::new(
                    path.iter().map(|p| (p[0], p[1])),
                    colour.mix(0.6).stroke_width(1),
                ))
                .map_err(|e| plot_err(title, e))?
                .label(format!("target {}", i + 1))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
                });
        }
        chart
            .draw_series(LineSeries::new(
                trace.vehicle_xy.iter().map(|p| (p[0], p[1])),
                BLACK.stroke_width(2),
            ))
            .map_err(|e| plot_err(title, e))?
            .label("vehicle")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
        if let Some(p) = trace.vehicle_xy.first() {
            chart
                .draw_series(std::iter::once(Circle::new(
                    (p[0], p[1]),
                    5,
                    BLACK.filled(),
                )))
                .map_err(|e| plot_err(title, e))?;
        }
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .position(SeriesLabelPosition::UpperRight)
            .draw()
            .map_err(|e| plot_err(title, e))?;
        root.present().map_err(|e| plot_err(title, e))?;
    }
    save_rgb(path, buf, w, h)
}
