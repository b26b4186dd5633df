//! The page in a real browser: Debian's headless Chromium, driven over the W3C WebDriver HTTP
//! protocol through a chromedriver this test starts on loopback (no Selenium, no Python).
//!
//! Fails, rather than skips, when Chromium or chromedriver is missing, unless
//! COURSE_CHECK_SKIP_BROWSER=1. Install them with `apt-get install -y chromium chromium-driver`.

use crate::pagekit;

use std::net::TcpListener;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

/// The W3C key under which WebDriver returns an element reference.
const ELEMENT: &str = "element-6066-11e4-a52e-4f735466cecf";

fn tool(env: &str, default: &str) -> PathBuf {
    std::env::var_os(env).map(PathBuf::from).unwrap_or_else(|| PathBuf::from(default))
}

/// Owns chromedriver and every session opened through it; dropping it (also on a failed
/// assertion) closes the browsers and stops the driver.
struct Driver {
    child: Child,
    base: String,
    agent: ureq::Agent,
    sessions: Vec<String>,
    _profiles: Vec<tempfile::TempDir>,
}

impl Driver {
    fn start(chromedriver: &Path, log: &Path) -> Driver {
        // Ask the OS for a free port, then hand it to chromedriver.
        let port = TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let child = Command::new(chromedriver)
            .arg(format!("--port={port}"))
            .arg(format!("--log-path={}", log.display()))
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap_or_else(|e| panic!("starting {}: {e}", chromedriver.display()));
        let agent: ureq::Agent = ureq::Agent::config_builder()
            .timeout_global(Some(Duration::from_secs(60)))
            .http_status_as_error(false)
            .build()
            .into();
        let mut d = Driver {
            child,
            base: format!("http://127.0.0.1:{port}"),
            agent,
            sessions: Vec::new(),
            _profiles: Vec::new(),
        };
        let deadline = Instant::now() + Duration::from_secs(20);
        loop {
            if let Ok(v) = d.request("GET", "/status", None)
                && v["ready"] == json!(true)
            {
                break;
            }
            if let Ok(Some(status)) = d.child.try_wait() {
                panic!("chromedriver exited early ({status}); see {}", log.display());
            }
            assert!(Instant::now() < deadline, "chromedriver not ready after 20 s; see {}", log.display());
            std::thread::sleep(Duration::from_millis(100));
        }
        d
    }

    /// One WebDriver command; returns its `value`, or the WebDriver error as text.
    fn request(&self, method: &str, path: &str, body: Option<Value>) -> Result<Value, String> {
        let url = format!("{}{path}", self.base);
        let resp = match method {
            "GET" => self.agent.get(&url).call(),
            "DELETE" => self.agent.delete(&url).call(),
            _ => self
                .agent
                .post(&url)
                .header("Content-Type", "application/json")
                .send(body.unwrap_or_else(|| json!({})).to_string()),
        };
        let mut resp = resp.map_err(|e| format!("{method} {path}: {e}"))?;
        let text = resp
            .body_mut()
            .with_config()
            .limit(200 * 1024 * 1024)
            .read_to_string()
            .map_err(|e| format!("{method} {path}: reading the answer: {e}"))?;
        let v: Value = serde_json::from_str(&text).map_err(|e| format!("{method} {path}: {e}: {text}"))?;
        let value = v.get("value").cloned().unwrap_or(Value::Null);
        if let Some(err) = value.get("error") {
            return Err(format!("{method} {path}: {err}: {}", value["message"]));
        }
        Ok(value)
    }

    fn session(&mut self, chromium: &Path, javascript: bool) -> Session<'_> {
        let profile = tempfile::tempdir().unwrap();
        let mut prefs = json!({});
        if !javascript {
            prefs = json!({"profile.managed_default_content_settings.javascript": 2});
        }
        let caps = json!({"capabilities": {"alwaysMatch": {
            "goog:chromeOptions": {
                "binary": chromium.display().to_string(),
                "args": ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                         "--disable-background-networking", "--disable-component-update", "--disable-sync",
                         "--disable-dev-shm-usage", "--hide-scrollbars", "--window-size=1280,900",
                         format!("--user-data-dir={}", profile.path().display())],
                "prefs": prefs
            },
            "timeouts": {"script": 10000, "pageLoad": 30000, "implicit": 0}
        }}});
        let v = self.request("POST", "/session", Some(caps)).expect("new WebDriver session");
        let id = v["sessionId"].as_str().expect("session id").to_string();
        self.sessions.push(id.clone());
        self._profiles.push(profile);
        Session { d: self, id }
    }
}

impl Drop for Driver {
    fn drop(&mut self) {
        for id in std::mem::take(&mut self.sessions) {
            let _ = self.request("DELETE", &format!("/session/{id}"), None);
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

struct Session<'a> {
    d: &'a Driver,
    id: String,
}

impl Session<'_> {
    fn cmd(&self, method: &str, path: &str, body: Option<Value>) -> Value {
        self.d.request(method, &format!("/session/{}{path}", self.id), body).unwrap_or_else(|e| panic!("{e}"))
    }

    fn open(&self, url: &str) {
        self.cmd("POST", "/url", Some(json!({"url": url})));
    }

    fn find(&self, css: &str) -> String {
        let v = self.cmd("POST", "/element", Some(json!({"using": "css selector", "value": css})));
        v[ELEMENT].as_str().unwrap_or_else(|| panic!("no element {css}")).to_string()
    }

    fn attr(&self, css: &str, name: &str) -> Option<String> {
        let el = self.find(css);
        self.cmd("GET", &format!("/element/{el}/attribute/{name}"), None).as_str().map(str::to_string)
    }

    fn text(&self, css: &str) -> String {
        let el = self.find(css);
        self.cmd("GET", &format!("/element/{el}/text"), None).as_str().unwrap_or("").to_string()
    }

    fn displayed(&self, css: &str) -> bool {
        let el = self.find(css);
        self.cmd("GET", &format!("/element/{el}/displayed"), None) == json!(true)
    }

    fn click(&self, css: &str) {
        let el = self.find(css);
        self.cmd("POST", &format!("/element/{el}/click"), None);
    }

    fn exec(&self, script: &str) -> Value {
        self.cmd("POST", "/execute/sync", Some(json!({"script": script, "args": []})))
    }

    fn screenshot(&self, css: Option<&str>, path: &Path) {
        let b64 = match css {
            Some(css) => {
                let el = self.find(css);
                self.cmd("GET", &format!("/element/{el}/screenshot"), None)
            }
            None => self.cmd("GET", "/screenshot", None),
        };
        let png = base64_decode(b64.as_str().expect("base64 PNG"));
        assert!(png.starts_with(b"\x89PNG"), "a PNG came back");
        std::fs::write(path, png).unwrap();
        println!("screenshot: {}", path.display());
    }
}

fn base64_decode(s: &str) -> Vec<u8> {
    let val = |c: u8| -> u32 {
        match c {
            b'A'..=b'Z' => (c - b'A') as u32,
            b'a'..=b'z' => (c - b'a' + 26) as u32,
            b'0'..=b'9' => (c - b'0' + 52) as u32,
            b'+' => 62,
            b'/' => 63,
            _ => panic!("not base64: {c}"),
        }
    };
    let clean: Vec<u8> = s.bytes().filter(|c| !c.is_ascii_whitespace() && *c != b'=').collect();
    let mut out = Vec::with_capacity(clean.len() * 3 / 4);
    for chunk in clean.chunks(4) {
        let mut n = 0u32;
        for (i, c) in chunk.iter().enumerate() {
            n |= val(*c) << (18 - 6 * i);
        }
        let bytes = [(n >> 16) as u8, (n >> 8) as u8, n as u8];
        out.extend_from_slice(&bytes[..chunk.len() - 1]);
    }
    out
}

#[test]
fn page_works_in_headless_chromium_with_and_without_javascript() {
    if std::env::var("COURSE_CHECK_SKIP_BROWSER").as_deref() == Ok("1") {
        println!("COURSE_CHECK_SKIP_BROWSER=1: browser test skipped");
        return;
    }
    let chromium = tool("COURSE_CHECK_CHROMIUM", "/usr/bin/chromium");
    let chromedriver = tool("COURSE_CHECK_CHROMEDRIVER", "/usr/bin/chromedriver");
    for t in [&chromium, &chromedriver] {
        assert!(
            t.exists(),
            "{} is missing: install it with `apt-get install -y chromium chromium-driver`, \
or set COURSE_CHECK_SKIP_BROWSER=1 to skip this test",
            t.display()
        );
    }
    let out = Path::new(env!("CARGO_TARGET_TMPDIR")).join("browser");
    let page = pagekit::write_page(&out, &pagekit::render_fixture());
    let url = format!("file://{}", page.display());
    let mut driver = Driver::start(&chromedriver, &out.join("chromedriver.log"));

    {
        let s = driver.session(&chromium, true);
        s.open(&url);
        assert_eq!(s.exec("return document.documentElement.classList.contains('js');"), json!(true));
        assert!(s.displayed("#replay-interactive"), "interactive replay shown with JS on");
        assert!(!s.displayed("#poster"), "the poster gives way to the interactive replay");
        assert!(s.displayed("#rates"));
        assert!(s.displayed("#losses") && s.displayed("#distances"));
        assert_eq!(s.exec("return document.querySelectorAll('#rates .rate-ci').length;"), json!(5));
        assert_eq!(s.exec("return document.querySelectorAll('#distances .dist-dot').length;"), json!(150));

        // Toggle: the drawn path switches to the other rollout and back.
        let clone_d = s.attr("#replay-path", "d").unwrap();
        s.click("#replay-toggle-broken");
        let broken_d = s.attr("#replay-path", "d").unwrap();
        assert_ne!(clone_d, broken_d, "toggle changes #replay-path");
        assert_eq!(s.attr("#replay-toggle-broken", "aria-pressed").as_deref(), Some("true"));
        assert!(s.text("#replay-readout").starts_with("Clone with obs_swap, frame 60 of 60"));

        // Scrubber: the tip marker moves along the path and the readout follows.
        let before = (s.attr("#replay-tip", "cx"), s.attr("#replay-tip", "cy"), s.text("#replay-readout"));
        s.exec(
            "var r = document.getElementById('replay-scrubber'); r.value = '10'; \
             r.dispatchEvent(new Event('input', {bubbles: true}));",
        );
        let after = (s.attr("#replay-tip", "cx"), s.attr("#replay-tip", "cy"), s.text("#replay-readout"));
        assert!(before.0 != after.0 || before.1 != after.1, "tip moved: {before:?} -> {after:?}");
        assert_ne!(before.2, after.2, "readout changed");
        assert!(after.2.contains("frame 10 of 60 (t = 1.0 s)"), "{}", after.2);

        s.click("#replay-toggle-clone");
        assert_eq!(s.attr("#replay-path", "d").unwrap(), clone_d);
        assert!(s.text("#replay-readout").starts_with("Clone, frame 10 of 60"));

        // At a desktop width every code panel is as wide as its longest line: none scrolls
        // sideways. The fixture's regions have lines of over 100 columns, so this is a real test.
        s.cmd("POST", "/window/rect", Some(json!({"width": 1400, "height": 900})));
        let panels = s.exec(
            "return {inner: window.innerWidth, panels: Array.from(document.querySelectorAll('pre.code')).map(function (p) { \
               return {region: p.closest('.code-panel').dataset.region, scroll: p.scrollWidth, client: p.clientWidth, \
                       longest: Math.max.apply(null, p.textContent.split('\\n').map(function (l) { return l.length; }))}; })};",
        );
        let list = panels["panels"].as_array().unwrap();
        assert_eq!(list.len(), 8, "{panels}");
        assert!(panels["inner"].as_u64().unwrap() >= 1390, "viewport: {panels}");
        assert!(list.iter().any(|p| p["longest"].as_u64().unwrap() > 100), "a long line is shown: {panels}");
        for p in list {
            assert!(
                p["scroll"].as_u64().unwrap() <= p["client"].as_u64().unwrap(),
                "code panel {} scrolls sideways at 1400 px: {p}",
                p["region"]
            );
        }
        s.cmd("POST", "/window/rect", Some(json!({"width": 1280, "height": 900})));

        // A picture for a person to look at: the replay mid-episode, the bars, the whole page.
        s.exec("document.getElementById('replay').scrollIntoView();");
        s.screenshot(Some("#replay"), &out.join("replay.png"));
        s.click("#replay-toggle-broken");
        s.exec(
            "var r = document.getElementById('replay-scrubber'); r.value = '60'; \
             r.dispatchEvent(new Event('input', {bubbles: true}));",
        );
        s.screenshot(Some("#replay"), &out.join("replay-broken.png"));
        s.screenshot(Some("#rates"), &out.join("rates.png"));
        s.exec("document.getElementById('distances').scrollIntoView();");
        s.screenshot(Some("#distances"), &out.join("distances.png"));
        s.exec("document.getElementById('losses').scrollIntoView();");
        s.screenshot(Some("#losses"), &out.join("losses.png"));
        let height =
            s.exec("return document.documentElement.scrollHeight;").as_u64().unwrap_or(900).min(16000);
        s.cmd("POST", "/window/rect", Some(json!({"width": 1280, "height": height})));
        s.exec("window.scrollTo(0, 0);");
        s.screenshot(None, &out.join("page.png"));
    }

    {
        let s = driver.session(&chromium, false);
        s.open(&url);
        assert_eq!(s.attr("html", "class"), None, "no script ran");
        assert!(s.displayed("#poster"), "poster visible without JS");
        assert!(s.displayed("#rates"), "rates visible without JS");
        assert!(!s.displayed("#replay-interactive"), "controls hidden without JS");
        assert!(!s.displayed("#replay-scrubber"));
        let poster = s.text("#poster");
        assert!(poster.contains("ends 0.025 m from the box"), "{poster}");
        assert!(poster.contains("clone 1.00, clone with obs_swap 0.33, no-op 0.03, random 0.00"), "{poster}");
        let rates = s.text("#rates");
        for want in ["Clone", "No-op", "Random", "1.00", "0.03", "0.33"] {
            assert!(rates.contains(want), "#rates shows {want}: {rates}");
        }
        // The lesson figures are drawn at build time: they read with script off.
        assert!(s.displayed("#losses") && s.displayed("#distances"));
        let losses = s.text("#losses");
        assert!(losses.contains("clean run: clone success 1.00"), "{losses}");
        assert!(losses.contains("same training loss at every one of the 40 epochs, to the bit"), "{losses}");
        let distances = s.text("#distances");
        assert!(
            distances.contains("clone: 30 of 30 inside") && distances.contains("tolerance 0.08 m"),
            "{distances}"
        );
        assert!(rates.contains("95% interval, pooled"), "{rates}");
        s.screenshot(Some("#poster"), &out.join("poster-nojs.png"));
    }
}
