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
        for (i, s) in trace.sigma.iter().enumerate() {
            let colour = TARGET_COLOURS[i % TARGET_COLOURS.len()];
            chart
                .draw_series(LineSeries::new(
                    s.iter().enumerate().map(|(k, v)| (k, *v)),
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
