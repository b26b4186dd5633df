//! The region-marker scanner on arbitrary source text: never panics, and what it returns
//! is consistent with the text (each region's body is the text between its markers, less the
//! marker lines of regions nested in it).
#![no_main]

use std::path::Path;

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let text = String::from_utf8_lossy(data);
    match course_check::regions::scan_source(Path::new("src/fuzz.rs"), &text) {
        Ok(regions) => {
            let lines: Vec<&str> = text.split_inclusive('\n').collect();
            for r in &regions {
                assert!(r.start_line >= 2 && r.start_line <= r.end_line + 1, "{r:?}");
                assert!(r.end_line < lines.len(), "{r:?}");
                let body: String = lines[r.start_line - 1..r.end_line]
                    .iter()
                    .filter(|l| !course_check::regions::is_marker(l))
                    .copied()
                    .collect();
                assert_eq!(body, r.text, "region {} body", r.name);
                assert!(course_check::regions::valid_name(&r.name));
            }
        }
        Err(errors) => {
            assert!(!errors.is_empty());
            for e in &errors {
                assert!(!e.contains('\n'), "one line per error: {e:?}");
            }
        }
    }
});
