//! A policy's `state.json` (the checkpoint and policy readers): any text, with the shipped
//! actor's bytes.
#![no_main]
use libfuzzer_sys::fuzz_target;

const ACTOR: &[u8] = include_bytes!("../../assets/policies/dsac_air/actor.bpk");

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else { return };
    let _ = huauv::agents::dsac::policy_file::load_policy_from_bytes(
        text,
        ACTOR,
        std::path::Path::new("fuzz"),
    );
});
