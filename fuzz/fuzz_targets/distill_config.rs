//! Distillation configs (`huauv distill --config`): parse and validate any text.
#![no_main]
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let _ = huauv::learn::distill::DistillConfig::from_toml_str(text, "fuzz.toml");
});
