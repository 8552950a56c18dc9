//! Frame sequences of an episode: every K control steps, one image per camera, encoded as PNG
//! once, written into a folder with zero-padded step numbers and/or handed on (to Rerun).

use std::path::PathBuf;

use super::{CameraView, FrameState, MAX_TRAIL_POINTS, Renderer, encode_png, frame_from_env};
use crate::error::{Error, Result};
use crate::scene::Domain;
use crate::task::MonitoringEnv;
use crate::team::TeamEnv;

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
    trail: Trail,
    /// A team's trails, one per vehicle ([`FrameSequence::follow_team`]).
    team_trails: Vec<Trail>,
}

/// A trail point every this many control steps (as the recordings keep it).
pub const TRAIL_EVERY_STEPS: u32 = 5;

/// An episode's trail as frames draw it: a point every [`TRAIL_EVERY_STEPS`] steps, the last
/// [`MAX_TRAIL_POINTS`], each with whether it was under the water surface.
#[derive(Clone, Debug, Default)]
pub struct Trail {
    points: std::collections::VecDeque<([f32; 3], bool)>,
}

impl Trail {
    /// Follows the episode: call at the reset (`step` 0, which clears it) and after every
    /// step.
    pub fn follow(&mut self, env: &MonitoringEnv, step: u32) {
        if step == 0 {
            self.points.clear();
        }
        let Some(world) = env.world() else {
            return;
        };
        if step.is_multiple_of(TRAIL_EVERY_STEPS) {
            let p = world.body_state().position;
            let under = env.scene().medium_at(env.domain(), p.z) == Domain::Water;
            if self.points.len() == MAX_TRAIL_POINTS {
                self.points.pop_front();
            }
            self.points.push_back((p.to_array(), under));
        }
    }

    /// Puts the trail into `frame`.
    pub fn draw_into(&self, frame: &mut FrameState) {
        frame.trail_m = self.points.iter().map(|(p, _)| *p).collect();
        frame.trail_under_water = self.points.iter().map(|(_, u)| *u).collect();
    }
}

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
            trail: Trail::default(),
            team_trails: Vec::new(),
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
        self.trail.follow(env, step);
    }

    /// [`FrameSequence::follow`] for every vehicle of a team (a vehicle out of its episode
    /// keeps its trail until the team resets).
    pub fn follow_team(&mut self, team: &TeamEnv, step: u32) {
        self.team_trails.resize_with(team.len(), Trail::default);
        for (k, trail) in self.team_trails.iter_mut().enumerate() {
            if let Some(member) = team.member(k).filter(|_| step == 0 || team.is_running(k)) {
                trail.follow(member, step);
            }
        }
    }

    /// Renders `env` now with every camera (with the trail [`FrameSequence::follow`] kept),
    /// writes the PNGs (if there is a folder) and returns the encoded frames.
    pub fn capture(&mut self, env: &MonitoringEnv, step: u32) -> Result<Vec<CapturedFrame>> {
        let Some(mut frame) = frame_from_env(env) else {
            return Ok(Vec::new());
        };
        self.trail.draw_into(&mut frame);
        self.capture_frame(&frame, step)
    }

    /// [`FrameSequence::capture`] of a team ([`super::frame_from_team`]: every vehicle in its
    /// colour with its trail, each ring on its claim in `claims`), seen from vehicle 0.
    pub fn capture_team(
        &mut self,
        team: &TeamEnv,
        claims: Option<&[usize]>,
        step: u32,
    ) -> Result<Vec<CapturedFrame>> {
        match super::frame_from_team(team, claims, &self.team_trails) {
            Some(frame) => self.capture_frame(&frame, step),
            None => Ok(Vec::new()),
        }
    }

    /// Renders `frame` with every camera, writes the PNGs (if there is a folder) and returns
    /// the encoded frames.
    fn capture_frame(&mut self, frame: &FrameState, step: u32) -> Result<Vec<CapturedFrame>> {
        let mut out = Vec::with_capacity(self.views.len());
        for &view in &self.views {
            let image = self.renderer.render(frame, view)?;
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
