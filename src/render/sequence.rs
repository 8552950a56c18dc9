//! Frame sequences of an episode: every K control steps, one image per camera, encoded as PNG
//! once, written into a folder with zero-padded step numbers and/or handed on (to Rerun).

use std::path::PathBuf;

use super::{CameraView, MAX_TRAIL_POINTS, Renderer, encode_png, frame_from_env};
use crate::error::{Error, Result};
use crate::scene::Domain;
use crate::task::MonitoringEnv;

/// One rendered, encoded frame.
#[derive(Clone, Debug)]
pub struct CapturedFrame {
    pub view: CameraView,
    pub step: u32,
    pub png: Vec<u8>,
}

/// Renders an episode's frames every `every` steps (step 0 and the last step included).
pub struct FrameSequence {
    renderer: Renderer,
    views: Vec<CameraView>,
    every: u32,
    /// Folder of the PNG files; `None` keeps frames in memory only (for Rerun).
    dir: Option<PathBuf>,
    written: usize,
    /// The episode's trail so far (a point every [`TRAIL_EVERY_STEPS`] steps, the last
    /// [`MAX_TRAIL_POINTS`]) and, per point, whether it was under the water surface.
    trail: std::collections::VecDeque<([f32; 3], bool)>,
}

/// A trail point every this many control steps (as the recordings keep it).
pub const TRAIL_EVERY_STEPS: u32 = 5;

impl CameraView {
    /// The view's name in file names and entity paths.
    pub fn name(self) -> &'static str {
        match self {
            CameraView::Chase => "chase",
            CameraView::Top => "top",
        }
    }

    /// `chase`, `top` or `both`.
    pub fn parse_list(text: &str) -> Result<Vec<CameraView>> {
        match text {
            "chase" => Ok(vec![CameraView::Chase]),
            "top" => Ok(vec![CameraView::Top]),
            "both" => Ok(vec![CameraView::Chase, CameraView::Top]),
            other => Err(Error::Unknown {
                kind: "camera",
                name: other.into(),
                expected: "chase, top, both".into(),
            }),
        }
    }
}

impl FrameSequence {
    /// A sequence drawn by `renderer`; `dir` (created if missing) receives
    /// `<view>_<step:06>.png` files.
    pub fn new(
        renderer: Renderer,
        views: Vec<CameraView>,
        every: u32,
        dir: Option<PathBuf>,
    ) -> Result<FrameSequence> {
        if every == 0 {
            return Err(Error::State("frames: --every must be at least 1".into()));
        }
        if views.is_empty() {
            return Err(Error::State("frames: no camera chosen".into()));
        }
        if let Some(d) = &dir {
            std::fs::create_dir_all(d).map_err(|source| Error::Io {
                path: d.clone(),
                action: "create folder",
                source,
            })?;
        }
        Ok(FrameSequence {
            renderer,
            views,
            every,
            dir,
            written: 0,
            trail: std::collections::VecDeque::with_capacity(MAX_TRAIL_POINTS),
        })
    }

    pub fn renderer(&self) -> &Renderer {
        &self.renderer
    }

    /// PNG files written so far.
    pub fn written(&self) -> usize {
        self.written
    }

    /// Whether step `step` gets a frame (`last`: the episode's final step).
    pub fn wants(&self, step: u32, last: bool) -> bool {
        step.is_multiple_of(self.every) || last
    }

    /// Follows the episode for the trail: call at the reset (`step` 0, which clears it) and
    /// after every step.
    pub fn follow(&mut self, env: &MonitoringEnv, step: u32) {
        if step == 0 {
            self.trail.clear();
        }
        let Some(world) = env.world() else {
            return;
        };
        if step.is_multiple_of(TRAIL_EVERY_STEPS) {
            let p = world.body_state().position;
            let under = env.scene().medium_at(env.domain(), p.z) == Domain::Water;
            if self.trail.len() == MAX_TRAIL_POINTS {
                self.trail.pop_front();
            }
            self.trail.push_back((p.to_array(), under));
        }
    }

    /// Renders `env` now with every camera (with the trail [`FrameSequence::follow`] kept),
    /// writes the PNGs (if there is a folder) and returns the encoded frames.
    pub fn capture(&mut self, env: &MonitoringEnv, step: u32) -> Result<Vec<CapturedFrame>> {
        let Some(mut frame) = frame_from_env(env) else {
            return Ok(Vec::new());
        };
        frame.trail_m = self.trail.iter().map(|(p, _)| *p).collect();
        frame.trail_under_water = self.trail.iter().map(|(_, u)| *u).collect();
        let mut out = Vec::with_capacity(self.views.len());
        for &view in &self.views {
            let image = self.renderer.render(&frame, view)?;
            let png = encode_png(&image)?;
            if let Some(dir) = &self.dir {
                let path = dir.join(format!("{}_{step:06}.png", view.name()));
                crate::config::write_atomically(&path, |tmp| std::fs::write(tmp, &png))?;
                self.written += 1;
            }
            out.push(CapturedFrame { view, step, png });
        }
        Ok(out)
    }
}
