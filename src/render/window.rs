//! A local live view (cargo feature `window`): the off-screen [`Renderer`] drawn into a desktop
//! window with winit, the episode stepping at real time (or faster) while you watch.
//!
//! The frames are the same images `--png` writes and Rerun shows: rendered off-screen, read
//! back, and copied to the window through softbuffer, so the view works with any adapter the
//! renderer works with (lavapipe included) and needs no surface support from the GPU.
//!
//! Keys: `C` switches between the chase and the top camera, `Space` pauses, `Esc` closes.
//! The window closes when the episode ends.

use std::num::NonZeroU32;
use std::rc::Rc;
use std::time::Instant;

use winit::application::ApplicationHandler;
use winit::event::{ElementState, KeyEvent, WindowEvent};
use winit::event_loop::{ActiveEventLoop, ControlFlow, EventLoop};
use winit::keyboard::{Key, NamedKey};
use winit::window::{Window, WindowId};

use super::{CameraView, Renderer, frame_from_env};
use crate::agents::Policy;
use crate::error::{Error, Result};
use crate::task::{MonitoringEnv, Observation};

/// How the live view runs.
#[derive(Clone, Debug)]
pub struct LiveViewOptions {
    pub view: CameraView,
    /// Window size at start (pixels).
    pub size: (u32, u32),
    /// Simulated seconds per wall-clock second (1: real time); 0 steps as fast as it draws.
    pub speed: f64,
    /// Control steps to run at most.
    pub max_steps: Option<u32>,
}

/// Runs one episode of `policy` from `reset(seed)` in a window until it ends or the window is
/// closed; returns the steps taken. Fails with a clear message when there is no display.
pub fn run_live_view(
    env: &mut MonitoringEnv,
    policy: &mut dyn Policy,
    seed: u64,
    options: LiveViewOptions,
) -> Result<u32> {
    let event_loop = EventLoop::new().map_err(|e| {
        Error::State(format!(
            "--window: no display to open a window on ({e}); use --png or --rerun instead"
        ))
    })?;
    event_loop.set_control_flow(ControlFlow::Poll);
    let observation = env.reset(seed);
    policy.reset(seed);
    let mut app = LiveView {
        env,
        policy,
        observation,
        options,
        window: None,
        error: None,
        steps: 0,
        done: false,
        paused: false,
        started: Instant::now(),
        sim_time_s: 0.0,
    };
    event_loop
        .run_app(&mut app)
        .map_err(|e| Error::State(format!("--window: the event loop failed: {e}")))?;
    match app.error {
        Some(e) => Err(e),
        None => Ok(app.steps),
    }
}

struct Shown {
    window: Rc<Window>,
    surface: softbuffer::Surface<Rc<Window>, Rc<Window>>,
    renderer: Renderer,
}

struct LiveView<'a> {
    env: &'a mut MonitoringEnv,
    policy: &'a mut dyn Policy,
    observation: Observation,
    options: LiveViewOptions,
    window: Option<Shown>,
    error: Option<Error>,
    steps: u32,
    done: bool,
    paused: bool,
    started: Instant,
    sim_time_s: f64,
}

impl LiveView<'_> {
    fn fail(&mut self, event_loop: &ActiveEventLoop, e: Error) {
        self.error = Some(e);
        event_loop.exit();
    }

    /// Steps until the simulation catches up with the wall clock (at `speed`), or one step.
    fn advance(&mut self) -> Result<()> {
        if self.done || self.paused {
            return Ok(());
        }
        let dt = self.env.scene().task.control_dt_s() as f64;
        let target_s = if self.options.speed > 0.0 {
            self.started.elapsed().as_secs_f64() * self.options.speed
        } else {
            self.sim_time_s + dt
        };
        while self.sim_time_s + dt <= target_s + 1e-9 && !self.done {
            let action = self.policy.act_privileged(&self.observation, self.env);
            let result = self.env.step(action)?;
            self.steps += 1;
            self.sim_time_s = result.info.time_s;
            self.done = result.terminated
                || result.truncated
                || result.info.error.is_some()
                || self.options.max_steps.is_some_and(|m| self.steps >= m);
            self.observation = result.observation;
        }
        Ok(())
    }

    fn draw(&mut self) -> Result<()> {
        let Some(shown) = self.window.as_mut() else {
            return Ok(());
        };
        let size = shown.window.inner_size();
        let (w, h) = (size.width.max(1), size.height.max(1));
        if shown.renderer.size() != (w, h) {
            shown.renderer = Renderer::new(self.env.scene(), self.env.domain(), w, h)?;
        }
        let Some(frame) = frame_from_env(self.env) else {
            return Ok(());
        };
        let image = shown.renderer.render(&frame, self.options.view)?;
        let (Some(nw), Some(nh)) = (NonZeroU32::new(w), NonZeroU32::new(h)) else {
            return Ok(());
        };
        shown
            .surface
            .resize(nw, nh)
            .map_err(|e| Error::State(format!("--window: cannot size the buffer: {e}")))?;
        let mut buffer = shown
            .surface
            .buffer_mut()
            .map_err(|e| Error::State(format!("--window: no buffer: {e}")))?;
        for (dst, px) in buffer.iter_mut().zip(image.pixels()) {
            let [r, g, b, _] = px.0;
            *dst = (r as u32) << 16 | (g as u32) << 8 | b as u32;
        }
        buffer
            .present()
            .map_err(|e| Error::State(format!("--window: cannot present: {e}")))?;
        let sigma: Vec<String> = self
            .env
            .targets()
            .map(|t| t.sigma.iter().map(|s| format!("{s:.2}")).collect())
            .unwrap_or_default();
        shown.window.set_title(&format!(
            "huauv: {} {} | step {} | t {:.1} s | sigma [{}]{}",
            self.env.scene().name,
            self.env.domain(),
            self.steps,
            self.sim_time_s,
            sigma.join(", "),
            if self.done {
                " | episode over"
            } else if self.paused {
                " | paused"
            } else {
                ""
            }
        ));
        Ok(())
    }
}

impl ApplicationHandler for LiveView<'_> {
    fn resumed(&mut self, event_loop: &ActiveEventLoop) {
        if self.window.is_some() {
            return;
        }
        let (w, h) = self.options.size;
        let attributes = Window::default_attributes()
            .with_title("huauv")
            .with_inner_size(winit::dpi::PhysicalSize::new(w, h));
        let shown = (|| -> Result<Shown> {
            let window = Rc::new(
                event_loop
                    .create_window(attributes)
                    .map_err(|e| Error::State(format!("--window: cannot open a window: {e}")))?,
            );
            let context = softbuffer::Context::new(Rc::clone(&window))
                .map_err(|e| Error::State(format!("--window: no display context: {e}")))?;
            let surface = softbuffer::Surface::new(&context, Rc::clone(&window))
                .map_err(|e| Error::State(format!("--window: no surface: {e}")))?;
            let size = window.inner_size();
            let renderer = Renderer::new(
                self.env.scene(),
                self.env.domain(),
                size.width.max(1),
                size.height.max(1),
            )?;
            Ok(Shown {
                window,
                surface,
                renderer,
            })
        })();
        match shown {
            Ok(s) => {
                self.started = Instant::now();
                self.window = Some(s);
            }
            Err(e) => self.fail(event_loop, e),
        }
    }

    fn window_event(&mut self, event_loop: &ActiveEventLoop, _id: WindowId, event: WindowEvent) {
        match event {
            WindowEvent::CloseRequested => event_loop.exit(),
            WindowEvent::KeyboardInput {
                event:
                    KeyEvent {
                        logical_key,
                        state: ElementState::Pressed,
                        ..
                    },
                ..
            } => match logical_key {
                Key::Named(NamedKey::Escape) => event_loop.exit(),
                Key::Named(NamedKey::Space) => self.paused = !self.paused,
                Key::Character(c) if c.eq_ignore_ascii_case("c") => {
                    self.options.view = match self.options.view {
                        CameraView::Chase => CameraView::Top,
                        CameraView::Top => CameraView::Chase,
                    }
                }
                _ => {}
            },
            WindowEvent::RedrawRequested => {
                if let Err(e) = self.draw() {
                    self.fail(event_loop, e);
                } else if self.done {
                    // The final frame is shown: the episode is over.
                    event_loop.exit();
                }
            }
            _ => {}
        }
    }

    fn about_to_wait(&mut self, event_loop: &ActiveEventLoop) {
        if let Err(e) = self.advance() {
            self.fail(event_loop, e);
            return;
        }
        if let Some(shown) = &self.window {
            shown.window.request_redraw();
        }
    }
}
