//! chapter.toml as an author might mistype it: parsing arbitrary text never panics, and a
//! chapter it accepts has valid settings (the run config validates).
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    let dir = Path::new("/course/chapters/ch5.8_real_loop");
    if let Ok(c) = course_check::chapter::Chapter::parse(Path::new("/course"), dir, &text, "chapter.toml") {
        c.run.validate().expect("an accepted chapter has a valid run config");
        assert!(!c.seeds.is_empty() && !c.tiers.is_empty());
    }
});
