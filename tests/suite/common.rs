//! Shared by the integration tests: where the offline model copy is, and a loopback server.

use std::io::{BufRead, BufReader, Write};
use std::net::TcpListener;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::thread;

/// The local copy of the Menagerie that tests fetch from (the machine is offline).
pub fn mirror() -> PathBuf {
    std::env::var_os("COURSE_CHECK_MIRROR")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../shared/menagerie"))
}

/// The lerobot venv's python (`COURSE_CHECK_LEROBOT_PYTHON`, set by `make test`). A missing
/// venv fails the test; `COURSE_CHECK_SKIP_INTEROP=1` skips it on a machine without one.
pub fn lerobot_python() -> Option<PathBuf> {
    interop_tool("COURSE_CHECK_LEROBOT_PYTHON", ".native/lerobot-venv/bin/python", "make lerobot")
}

/// The SO-101 scene fetched from the offline mirror into `dir/cache`, compiled.
/// An interop tool at `$var`, else at `default` under the crate: a missing one fails the
/// test (saying which `make` target installs it); COURSE_CHECK_SKIP_INTEROP=1 skips instead.
pub fn interop_tool(var: &str, default: &str, make: &str) -> Option<PathBuf> {
    if std::env::var_os("COURSE_CHECK_SKIP_INTEROP").is_some() {
        return None;
    }
    let tool = std::env::var_os(var)
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(default));
    assert!(
        tool.exists(),
        "no {} at {}: run `{make}` (or set COURSE_CHECK_SKIP_INTEROP=1)",
        default,
        tool.display()
    );
    Some(tool)
}

pub fn model(dir: &std::path::Path) -> Arc<mujoco_rs::prelude::MjModel> {
    let mirror = mirror();
    let cache = dir.join("cache");
    course_check::fetch::fetch_and_load(
        Some(&cache),
        Some(mirror.to_str().unwrap()),
        course_check::fetch::DEFAULT_REF,
    )
    .unwrap()
    .0
}

/// A recursive copy of a folder of plain files.
pub fn copy_dir(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let dest = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &dest);
        } else {
            std::fs::copy(entry.path(), dest).unwrap();
        }
    }
}

pub fn bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_course-check"))
}

/// A tiny HTTP/1.1 file server on 127.0.0.1 serving `root`. The first `fail_first` requests
/// get a 503, to exercise retries. It stops after `max_requests` requests.
pub struct Server {
    pub url: String,
    pub requests: Arc<AtomicUsize>,
}

pub fn serve(root: PathBuf, fail_first: usize, max_requests: usize) -> Server {
    serve_with(root, Serve { fail_first, max_requests, ..Serve::default() })
}

/// How the loopback server misbehaves.
#[derive(Default, Clone, Copy)]
pub struct Serve {
    pub fail_first: usize,
    pub max_requests: usize,
    /// Wait this long before answering each request (a slow link).
    pub delay: std::time::Duration,
    /// Accept, read the request, then answer nothing and hold the connection this long.
    pub stall: Option<std::time::Duration>,
}

pub fn serve_with(root: PathBuf, opts: Serve) -> Server {
    let Serve { fail_first, max_requests, delay, stall } = opts;
    let listener = TcpListener::bind("127.0.0.1:0").expect("bind loopback");
    let url = format!("http://{}", listener.local_addr().unwrap());
    let requests = Arc::new(AtomicUsize::new(0));
    let counter = requests.clone();
    thread::spawn(move || {
        for stream in listener.incoming().take(max_requests) {
            let Ok(mut stream) = stream else { continue };
            let n = counter.fetch_add(1, Ordering::SeqCst);
            let mut line = String::new();
            let mut reader = BufReader::new(stream.try_clone().unwrap());
            if reader.read_line(&mut line).is_err() {
                continue;
            }
            // Drain the headers.
            loop {
                let mut h = String::new();
                if reader.read_line(&mut h).unwrap_or(0) == 0 || h == "\r\n" {
                    break;
                }
            }
            if let Some(hold) = stall {
                // Keep the socket open without a byte of answer, on its own thread so the
                // next connection is accepted (and stalled) too.
                thread::spawn(move || {
                    thread::sleep(hold);
                    drop(stream);
                });
                continue;
            }
            thread::sleep(delay);
            let path = line.split_whitespace().nth(1).unwrap_or("/").trim_start_matches('/').to_string();
            let file = root.join(&path);
            let (status, body) = if n < fail_first {
                ("503 Service Unavailable", b"busy".to_vec())
            } else if path.contains("..") {
                ("403 Forbidden", Vec::new())
            } else {
                match std::fs::read(&file) {
                    Ok(b) => ("200 OK", b),
                    Err(_) => ("404 Not Found", b"<html>not found</html>".to_vec()),
                }
            };
            let head =
                format!("HTTP/1.1 {status}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n", body.len());
            let _ = stream.write_all(head.as_bytes());
            let _ = stream.write_all(&body);
        }
    });
    Server { url, requests }
}
