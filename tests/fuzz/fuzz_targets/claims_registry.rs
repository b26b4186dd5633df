//! The claims registry parser on arbitrary JSON text: never panics; a registry it accepts
//! can be judged (on empty figures) without panicking either.
#![no_main]

use course_check::claims::{Registry, SeedFigures, judge};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    match Registry::parse(&text, "checks/fuzz.json") {
        Ok(reg) => {
            for c in &reg.claims {
                let _ = judge(c, &[SeedFigures::default()]);
                let _ = judge(c, &[]);
            }
        }
        Err(e) => {
            let msg = format!("{e:#}");
            assert!(msg.contains("checks/fuzz.json"), "error names the file: {msg}");
        }
    }
});
