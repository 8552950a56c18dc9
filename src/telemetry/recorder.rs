//! Recording an episode: telemetry and rendered frames together, as one [`EpisodeObserver`].

use super::{EpisodeLogOptions, EpisodeLogger, Telemetry, join};
use crate::error::Error;
use crate::eval::EpisodeObserver;
use crate::render::FrameSequence;
use crate::task::{Action, MonitoringEnv, StepResult};

/// Logs an episode to `telemetry` (if any) and renders its frames (if any): frames go to
/// their PNG folder and, with telemetry, to `ROOT/camera/<view>` as PNG images.
///
/// A frame that fails to render (a lost device, a full disk) stops the frames, keeps the
/// error in [`EpisodeRecorder::frame_error`], and lets the episode and its telemetry go on.
pub struct EpisodeRecorder<'a> {
    telemetry: Option<&'a mut Telemetry>,
    frames: Option<&'a mut FrameSequence>,
    options: EpisodeLogOptions,
    logger: Option<EpisodeLogger>,
    last_frame_step: Option<u32>,
    last_step: u32,
    pub frame_error: Option<Error>,
}

impl<'a> EpisodeRecorder<'a> {
    pub fn new(
        telemetry: Option<&'a mut Telemetry>,
        frames: Option<&'a mut FrameSequence>,
        options: EpisodeLogOptions,
    ) -> Self {
        EpisodeRecorder {
            telemetry,
            frames,
            options,
            logger: None,
            last_frame_step: None,
            last_step: 0,
            frame_error: None,
        }
    }

    fn capture(&mut self, env: &MonitoringEnv, step: u32) {
        let Some(frames) = self.frames.as_deref_mut() else {
            return;
        };
        if self.frame_error.is_some() || self.last_frame_step == Some(step) {
            return;
        }
        self.last_frame_step = Some(step);
        match frames.capture(env, step) {
            Ok(captured) => {
                if let Some(t) = self.telemetry.as_deref() {
                    for f in captured {
                        let path = join(&self.options.root, &format!("camera/{}", f.view.name()));
                        t.png(&path, f.png);
                    }
                }
            }
            Err(e) => self.frame_error = Some(e),
        }
    }
}

impl EpisodeObserver for EpisodeRecorder<'_> {
    fn on_reset(&mut self, env: &MonitoringEnv) {
        self.last_frame_step = None;
        self.last_step = 0;
        if let Some(t) = self.telemetry.as_deref_mut() {
            self.logger = Some(EpisodeLogger::begin(t, env, self.options.clone()));
        }
        if let Some(frames) = self.frames.as_deref_mut() {
            frames.follow(env, 0);
        }
        self.capture(env, 0);
    }

    fn on_step(&mut self, env: &MonitoringEnv, action: &Action, result: &StepResult) {
        let step = result.info.step;
        self.last_step = step;
        if let (Some(t), Some(logger)) = (self.telemetry.as_deref_mut(), self.logger.as_mut()) {
            logger.log_step(t, env, action, result);
        }
        if let Some(frames) = self.frames.as_deref_mut() {
            frames.follow(env, step);
        }
        if self.frames.as_deref().is_some_and(|f| f.wants(step, false)) {
            self.capture(env, step);
        }
    }

    fn on_end(&mut self, env: &MonitoringEnv) {
        // The final frame, whatever step the episode ended on.
        self.capture(env, self.last_step);
    }
}
