//! The chapter's directive parser on arbitrary markdown: never panics, and every directive
//! found is on a line of the text.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let md = String::from_utf8_lossy(data);
    let lines = md.split('\n').count();
    for d in course_check::page::directives(&md) {
        assert!(d.line >= 1 && d.line <= lines, "{d:?} in {lines} lines");
    }
});
