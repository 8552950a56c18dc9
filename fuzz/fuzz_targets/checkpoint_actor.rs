//! A policy's `actor.bpk` (burn's record format, read by the checkpoint and policy readers):
//! any bytes, with the shipped `state.json` re-hashed to them so they reach the decoder.
#![no_main]
use libfuzzer_sys::fuzz_target;

const STATE: &str = include_str!("../../assets/policies/dsac_air/state.json");

fuzz_target!(|data: &[u8]| {
    use huauv::agents::dsac::policy_file::{fnv1a64, load_policy_from_bytes};
    let shipped = fnv1a64(include_bytes!("../../assets/policies/dsac_air/actor.bpk"));
    let state = STATE.replace(&format!("{shipped:016x}"), &format!("{:016x}", fnv1a64(data)));
    let _ = load_policy_from_bytes(&state, data, std::path::Path::new("fuzz"));
});
