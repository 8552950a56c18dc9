//! The job behind `huauv train`: the run with its telemetry attached through the observer.

use super::observer::{Both, TrainObserver};
use super::{TrainOptions, TrainOutcome, train};
use crate::error::Result;

/// The job behind `huauv train`: resolves `options` ([`TrainOptions::spec`]), opens their
/// telemetry (metrics and recorded episodes, see [`crate::telemetry::TrainingTelemetry`]),
/// trains or resumes the run ([`train`]) telling `observer` how it goes, and finishes the
/// telemetry. Print the outcome for the command's closing lines.
pub fn run(options: &TrainOptions, observer: &mut dyn TrainObserver) -> Result<TrainOutcome> {
    use crate::telemetry::{SinkSpec, Telemetry, TrainingTelemetry};
    let spec = options.spec()?;
    let sinks = options
        .sinks
        .iter()
        .map(|s| s.parse())
        .collect::<Result<Vec<SinkSpec>>>()?;
    let mut telemetry = if sinks.is_empty() {
        None
    } else {
        Some(Telemetry::open(
            &format!("train {}", spec.out.display()),
            &sinks,
            Default::default(),
        )?)
    };
    let t0 = std::time::Instant::now();
    let summary = {
        let mut logged = telemetry.as_mut().map(|t| {
            TrainingTelemetry::new(
                t,
                spec.scenes[0].clone(),
                spec.domain,
                spec.vehicle.clone(),
                options.record_every,
            )
        });
        let mut both = Both(
            observer,
            logged.as_mut().map(|l| l as &mut dyn TrainObserver),
        );
        train(&spec, &mut both)?
    };
    let wall_s = t0.elapsed().as_secs_f64();
    Ok(TrainOutcome {
        summary,
        run_dir: spec.out,
        wall_s,
        telemetry: crate::telemetry::finish_telemetry(telemetry)?,
    })
}
