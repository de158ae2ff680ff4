//! The web client in a real browser: headless Chromium driven over WebDriver (Debian's `chromium` and
//! `chromium-driver`) against the real router on a local port, with small built-ins and the CPU renderer so the
//! test is quick and needs no GPU. It drags the view, checks that previews with a changed camera arrive and that
//! the frame after release is full quality, provokes a server error, and saves a screenshot; it edits the transfer
//! function (points added and dragged on the editor's canvas, a library material picked, a preset loaded) on a
//! built-in and on an uploaded CT at 1200x900, where the panel must not scroll sideways; and it renders the head as
//! isosurfaces with a directional light and shadows, moving the iso value and a lighting slider.
//!
//! Runs only with `SPECTRAVOL_BROWSER_TESTS=1` (scripts/test sets it and installs the browser); with the variable
//! set and no browser installed it fails.
//!
//! The WebDriver commands go through the tests' shared blocking HTTP client (`spectravol_tests::Client`, on
//! `reqwest`), as does the CT upload: the W3C protocol is plain JSON on localhost, and this keeps a WebDriver crate
//! and its dependency tree out of the build.

use serde_json::{json, Value};
use spectravol_server::config::Limits;
use spectravol_server::service::backend::RenderBackends;
use spectravol_server::service::builtins::{builtin_datasets_sized, register_builtins};
use spectravol_server::service::cpu::CpuBackend;
use spectravol_server::service::datasets::DatasetStore;
use spectravol_server::service::materials::OpticsLibrary;
use spectravol_server::{app, AppState};
use spectravol_tests::{Body, Client, Method};
use std::net::{SocketAddr, TcpListener};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

const CHROMIUM: &str = "/usr/bin/chromium";
const CHROMEDRIVER: &str = "/usr/bin/chromedriver";
const ELEMENT_KEY: &str = "element-6066-11e4-a52e-4f735466cecf";

/// Starts the service on 127.0.0.1:0 in a background runtime; returns its address.
fn start_server() -> SocketAddr {
    start_server_with(Some(48))
}

/// [`start_server`] with built-ins of `small`^3 voxels, or full size for `None`.
fn start_server_with(small: Option<u32>) -> SocketAddr {
    // Full frames of the full-size built-ins at the default view take 10-50 s in the test profile on 2 shared cores
    // (spectral head and convection the longest): the default 60 s request timeout would make a slow or busy CI
    // host fail on timing, which this test does not assert.
    let limits = Limits {
        request_timeout: Duration::from_secs(300),
        ..Limits::default()
    };
    let store = Arc::new(DatasetStore::new(limits.memory_budget_bytes));
    register_builtins(&store, builtin_datasets_sized(small));
    let materials = Arc::new(OpticsLibrary::default());
    let backends = RenderBackends::cpu_only(Box::new(CpuBackend::new(materials.clone())));
    let state = AppState::new(limits, store, backends, materials).unwrap();
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    listener.set_nonblocking(true).unwrap();
    let addr = listener.local_addr().unwrap();
    std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async move {
            let listener = tokio::net::TcpListener::from_std(listener).unwrap();
            let limits = spectravol_server::config::ConnectionLimits::default();
            spectravol_server::serve::serve(listener, app(state), limits, std::future::pending())
                .await
                .unwrap();
        });
    });
    addr
}

/// The browser tests run one at a time: two browsers on this machine's cores would distort the measured preview
/// rate and each other's timeouts.
static ONE_BROWSER_AT_A_TIME: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Kills chromedriver (and with it the browser) when the test ends, pass or fail.
struct Driver {
    child: Child,
    /// For chromedriver's port.
    http: Client,
    session: Option<String>,
}

impl Drop for Driver {
    fn drop(&mut self) {
        if let Some(s) = self.session.take() {
            let _ = self
                .http
                .try_send(Method::DELETE, &format!("/session/{s}"), Body::Empty);
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Driver {
    fn start(tmp: &Path) -> Driver {
        Self::start_sized(tmp, (900, 600))
    }

    /// A browser with a window of `size` CSS pixels.
    fn start_sized(tmp: &Path, size: (u32, u32)) -> Driver {
        for bin in [CHROMIUM, CHROMEDRIVER] {
            assert!(
                Path::new(bin).exists(),
                "{bin} is missing: the browser test needs Debian's `chromium` and `chromium-driver`; run scripts/test \
                 (it installs them) or unset SPECTRAVOL_BROWSER_TESTS"
            );
        }
        let port = TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let child = Command::new(CHROMEDRIVER)
            .arg(format!("--port={port}"))
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let mut d = Driver {
            child,
            http: Client::local(port),
            session: None,
        };
        let t0 = Instant::now();
        loop {
            if let Ok(r) = d.http.try_send(Method::GET, "/status", Body::Empty) {
                if r.status == 200
                    && serde_json::from_slice::<Value>(&r.body).is_ok_and(|v| v["value"]["ready"] == true)
                {
                    break;
                }
            }
            assert!(t0.elapsed() < Duration::from_secs(20), "chromedriver did not start");
            std::thread::sleep(Duration::from_millis(100));
        }
        // One profile per browser: Chromium instances sharing one would hand their windows to each other.
        static BROWSERS: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let n = BROWSERS.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let profile = tmp.join(format!("chromium-profile-{}-{n}", std::process::id()));
        let _ = std::fs::remove_dir_all(&profile);
        let caps = json!({ "capabilities": { "alwaysMatch": {
            "browserName": "chrome",
            "goog:chromeOptions": { "binary": CHROMIUM, "args": [
                "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking", "--no-first-run",
                "--disable-dev-shm-usage", format!("--window-size={},{}", size.0, size.1),
                format!("--user-data-dir={}", profile.display()),
            ] }
        } } });
        let v = d.call("POST", "/session", Some(caps));
        d.session = Some(v["sessionId"].as_str().expect("no session id").to_string());
        d
    }

    /// A WebDriver command; panics with the driver's message on an error.
    fn call(&self, method: &str, path: &str, body: Option<Value>) -> Value {
        let path = match &self.session {
            Some(s) => format!("/session/{s}{path}"),
            None => path.to_string(),
        };
        let body = body.or_else(|| (method == "POST").then(|| json!({})));
        let verb = Method::from_bytes(method.as_bytes()).expect("an HTTP method");
        let r = self.http.send(verb, &path, body.map_or(Body::Empty, Body::Json));
        let text = r.text();
        let v: Value = serde_json::from_str(&text).unwrap_or_else(|e| panic!("{method} {path}: {e}: {text}"));
        assert_eq!(r.status, 200, "{method} {path}: {v}");
        v["value"].clone()
    }

    fn js(&self, script: &str) -> Value {
        self.call("POST", "/execute/sync", Some(json!({ "script": script, "args": [] })))
    }

    fn page_state(&self) -> Value {
        self.js("return JSON.parse(JSON.stringify(window.spectravol || null));")
    }

    /// Polls the page state until `ok` holds.
    fn wait_for(&self, what: &str, timeout: Duration, ok: impl Fn(&Value) -> bool) -> Value {
        let t0 = Instant::now();
        loop {
            let s = self.page_state();
            if ok(&s) {
                return s;
            }
            assert!(
                t0.elapsed() < timeout,
                "timed out waiting for {what}; {}",
                state_summary(&s)
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    fn element(&self, css: &str) -> String {
        let v = self.call(
            "POST",
            "/element",
            Some(json!({ "using": "css selector", "value": css })),
        );
        v[ELEMENT_KEY].as_str().unwrap().to_string()
    }
}

/// What a failed wait reports: the scheduler's and the last frames' state first (CI keeps only the start of a long
/// message), the whole page state after it.
fn state_summary(s: &Value) -> String {
    let frames = s["frames"]
        .as_array()
        .map_or(&[][..], |f| &f[f.len().saturating_sub(3)..]);
    let brief = |f: &Value| json!({ "seq": f["seq"], "quality": f["quality"], "width": f["width"] });
    format!(
        "seq {} shown {} in flight {} ({}), error {}, last request {} {}, last frames {}; page state: {s}",
        s["seq"],
        s["shownSeq"],
        s["inFlight"],
        s["inFlightQuality"],
        s["error"],
        s["lastRequest"]["seq"],
        s["lastRequest"]["quality"],
        Value::Array(frames.iter().map(brief).collect()),
    )
}

/// A drag across the view: `moves` pointer moves of 10 CSS pixels, `ms` apart, then release.
fn drag(d: &Driver, canvas: &str, moves: usize, ms: u64) {
    let mut actions = vec![
        json!({ "type": "pointerMove", "duration": 0, "origin": { ELEMENT_KEY: canvas }, "x": -80, "y": 0 }),
        json!({ "type": "pointerDown", "button": 0 }),
    ];
    for _ in 0..moves {
        actions.push(json!({ "type": "pointerMove", "duration": ms, "origin": "pointer", "x": 10, "y": 2 }));
    }
    actions.push(json!({ "type": "pointerUp", "button": 0 }));
    d.call(
        "POST",
        "/actions",
        Some(
            json!({ "actions": [{ "type": "pointer", "id": "mouse", "parameters": { "pointerType": "mouse" },
            "actions": actions }] }),
        ),
    );
}

/// A settled full frame: the newest request answered, full quality, nothing in flight.
fn settled_full(s: &Value) -> bool {
    s["last"]["quality"] == "full" && s["inFlight"] == false && s["shownSeq"] == s["seq"]
}

/// A settled full frame newer than request `seq`, or an error on the page.
fn newer_full_or_error(seq: u64) -> impl Fn(&Value) -> bool {
    move |s: &Value| (settled_full(s) && s["shownSeq"].as_u64().unwrap_or(0) > seq) || s["error"].is_string()
}

/// Picks `value` in the page's select `id` as a user would: sets it and sends the `change` event.
fn choose(d: &Driver, id: &str, value: &str) {
    d.js(&format!(
        "const m = document.getElementById('{id}'); m.value = '{value}'; m.dispatchEvent(new Event('change'));"
    ));
}

/// A hash of the pixels on the view's canvas: tells whether the frame shown changed.
fn view_hash(d: &Driver) -> u64 {
    d.js(
        "const c = document.getElementById('view'); const px = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;\
         let h = 2166136261; for (let i = 0; i < px.length; i++) { if (i % 4 !== 3) { h ^= px[i]; h = Math.imul(h, 16777619); } }\
         return h >>> 0;",
    )
    .as_u64()
    .expect("a hash")
}

/// A press at `from` (CSS pixels from the element's centre, WebDriver's origin), `moves` moves of `step`, release.
fn drag_on(d: &Driver, element: &str, from: (i64, i64), moves: usize, step: (i64, i64)) {
    let mut actions = vec![
        json!({ "type": "pointerMove", "duration": 0, "origin": { ELEMENT_KEY: element }, "x": from.0, "y": from.1 }),
        json!({ "type": "pointerDown", "button": 0 }),
    ];
    for _ in 0..moves {
        actions.push(json!({ "type": "pointerMove", "duration": 100, "origin": "pointer", "x": step.0, "y": step.1 }));
    }
    actions.push(json!({ "type": "pointerUp", "button": 0 }));
    d.call(
        "POST",
        "/actions",
        Some(
            json!({ "actions": [{ "type": "pointer", "id": "mouse", "parameters": { "pointerType": "mouse" },
            "actions": actions }] }),
        ),
    );
}

/// Where the editor draws its selected point, in CSS pixels from the editor canvas's centre.
fn selected_point_offset(d: &Driver) -> (i64, i64) {
    let v = d.js(
        "const e = window.spectravolEditor; const p = e.pointPosition(e.selected); const c = e.el.canvas;\
         return [Math.round(p.x - c.clientWidth / 2), Math.round(p.y - c.clientHeight / 2)];",
    );
    (v[0].as_i64().expect("x offset"), v[1].as_i64().expect("y offset"))
}

/// The transfer function a request sent, as (value, rgb, alpha) rounded to 1e-6, and the editor's points alike.
fn sent_and_shown_points(s: &Value) -> (Vec<String>, Vec<String>) {
    let fmt = |p: &Value| {
        let r = |v: &Value| format!("{:.6}", v.as_f64().unwrap_or(f64::NAN));
        let rgb: Vec<String> = p["rgb"]
            .as_array()
            .map(|a| a.iter().map(r).collect())
            .unwrap_or_default();
        format!("{} {} {}", r(&p["value"]), rgb.join(","), r(&p["alpha"]))
    };
    let list = |v: &Value| v.as_array().map(|a| a.iter().map(fmt).collect()).unwrap_or_default();
    (
        list(&s["lastRequest"]["body"]["transfer_function"]["points"]),
        list(&s["editor"]["points"]),
    )
}

/// Uploads `body` with `POST /api/v1/datasets?{query}` to the service at `addr`; returns the new dataset's id.
fn upload(addr: SocketAddr, query: &str, body: &[u8]) -> String {
    let r = Client::new(addr).post(&format!("/api/v1/datasets?{query}"), "application/octet-stream", body);
    assert_eq!(r.status, 201, "upload failed: {} {}", r.status, r.text());
    r.json()["id"].as_str().expect("an id").to_string()
}

/// Raw little-endian i16 voxels of an `n`^3 CT-like phantom in Hounsfield units: air around a ball of soft tissue
/// with a bone core.
fn ct_phantom(n: i32) -> Vec<u8> {
    let mut out = Vec::with_capacity((n * n * n * 2) as usize);
    let c = (n - 1) as f64 / 2.0;
    for z in 0..n {
        for y in 0..n {
            for x in 0..n {
                let r = [x, y, z]
                    .iter()
                    .map(|&v| (f64::from(v) - c).powi(2))
                    .sum::<f64>()
                    .sqrt()
                    / c;
                let hu: i16 = match r {
                    r if r < 0.35 => 1200,
                    r if r < 0.85 => 40,
                    _ => -1000,
                };
                out.extend_from_slice(&hu.to_le_bytes());
            }
        }
    }
    out
}

fn base64_decode(s: &str) -> Vec<u8> {
    let val = |c: u8| match c {
        b'A'..=b'Z' => c - b'A',
        b'a'..=b'z' => c - b'a' + 26,
        b'0'..=b'9' => c - b'0' + 52,
        b'+' => 62,
        _ => 63,
    };
    let bytes: Vec<u8> = s
        .bytes()
        .filter(|c| c.is_ascii_alphanumeric() || *c == b'+' || *c == b'/')
        .collect();
    let mut out = Vec::with_capacity(bytes.len() * 3 / 4);
    for chunk in bytes.chunks(4) {
        let n = chunk.iter().fold(0u32, |acc, c| (acc << 6) | u32::from(val(*c))) << (6 * (4 - chunk.len()));
        out.extend_from_slice(&n.to_be_bytes()[1..chunk.len()]);
    }
    out
}

#[test]
fn web_client_orbits_and_reports_errors_in_chromium() {
    if std::env::var("SPECTRAVOL_BROWSER_TESTS").ok().as_deref() != Some("1") {
        eprintln!(
            "\n*** NOTE: the browser test of the web client did NOT run: set SPECTRAVOL_BROWSER_TESTS=1 or use \
             scripts/test (which installs chromium and chromium-driver) ***\n"
        );
        return;
    }
    let _one = ONE_BROWSER_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let t0 = Instant::now();
    let tmp = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    let addr = start_server();
    let d = Driver::start(&tmp);

    // A small frame cap keeps the CPU renderer quick on a shared machine.
    d.call(
        "POST",
        "/url",
        Some(json!({ "url": format!("http://{addr}/?dataset=cube&maxside=256") })),
    );
    let first = d.wait_for("the first full frame", Duration::from_secs(30), settled_full);
    assert_eq!(first["error"], Value::Null);
    let az0 = first["last"]["azimuth"].as_f64().unwrap();
    let full_w = first["last"]["width"].as_u64().unwrap();
    assert!(full_w > 16 && full_w <= 256, "full width {full_w}");
    assert!(first["last"]["renderer"].as_str().is_some_and(|r| !r.is_empty()));
    assert_eq!(first["last"]["settings"]["renderer"], "cpu");
    // The page shows the reported settings.
    let shown = d.js("return document.getElementById('info-settings').textContent;");
    assert!(shown.as_str().unwrap().contains("\"bands\""), "{shown}");

    // Drag left to right in steps, long enough for several previews.
    let canvas = d.element("#view");
    let mut actions = vec![
        json!({ "type": "pointerMove", "duration": 0, "origin": { ELEMENT_KEY: canvas }, "x": -60, "y": 0 }),
        json!({ "type": "pointerDown", "button": 0 }),
    ];
    for _ in 0..12 {
        actions.push(json!({ "type": "pointerMove", "duration": 120, "origin": "pointer", "x": 10, "y": 2 }));
    }
    actions.push(json!({ "type": "pointerUp", "button": 0 }));
    let drag = json!({ "actions": [{ "type": "pointer", "id": "mouse", "parameters": { "pointerType": "mouse" },
        "actions": actions }] });
    let seq_before = first["seq"].as_u64().unwrap();
    d.call("POST", "/actions", Some(drag));

    let after = d.wait_for("the full frame after the drag", Duration::from_secs(30), |s| {
        settled_full(s) && s["shownSeq"].as_u64().unwrap_or(0) > seq_before
    });
    let frames = after["frames"].as_array().unwrap();
    let previews: Vec<&Value> = frames
        .iter()
        .filter(|f| f["seq"].as_u64().unwrap() > seq_before && f["quality"] == "preview")
        .collect();
    assert!(!previews.is_empty(), "no preview frames during the drag: {frames:?}");
    // The preview rate during the drag: printed for docs/benchmarks.md, not asserted (timing is the bench's job).
    let shown: Vec<f64> = previews.iter().filter_map(|p| p["shownAt"].as_f64()).collect();
    if let (Some(t_first), Some(t_last)) = (shown.first(), shown.last()) {
        let span_s = (t_last - t_first) / 1e3;
        let rate = if span_s > 0.0 {
            (shown.len() - 1) as f64 / span_s
        } else {
            0.0
        };
        println!(
            "web client preview rate: {} previews during a 1.44 s drag, {rate:.1} per second between the first and \
             the last ({}x{} previews of a {}x{} view, {})",
            shown.len(),
            previews[0]["width"],
            previews[0]["height"],
            full_w,
            first["last"]["height"],
            first["last"]["settings"]["mode"],
        );
    }
    for p in &previews {
        assert_ne!(
            p["azimuth"].as_f64().unwrap(),
            az0,
            "preview without a camera change: {p}"
        );
        assert!(p["width"].as_u64().unwrap() < full_w, "preview not cheaper: {p}");
    }
    let last = &after["last"];
    assert_eq!(last["quality"], "full");
    assert_eq!(last["width"].as_u64().unwrap(), full_w);
    assert_ne!(
        last["azimuth"].as_f64().unwrap(),
        az0,
        "the final frame has the old camera"
    );
    assert_eq!(
        last["azimuth"], after["camera"]["azimuth"],
        "the final frame is not the current camera"
    );
    // Shown frames only ever move forward.
    let seqs: Vec<u64> = frames.iter().map(|f| f["seq"].as_u64().unwrap()).collect();
    assert!(seqs.windows(2).all(|w| w[0] < w[1]), "frames out of order: {seqs:?}");

    // The keyboard alone: ArrowLeft on the focused view orbits by 5 degrees and settles on a full frame.
    let az1 = after["camera"]["azimuth"].as_f64().unwrap();
    let seq1 = after["seq"].as_u64().unwrap();
    d.call(
        "POST",
        &format!("/element/{canvas}/value"),
        Some(json!({ "text": "\u{E012}" })),
    );
    let keyed = d.wait_for("the full frame after a key press", Duration::from_secs(30), |s| {
        settled_full(s) && s["shownSeq"].as_u64().unwrap_or(0) > seq1
    });
    let az2 = keyed["last"]["azimuth"].as_f64().unwrap();
    assert!(
        ((az2 - az1).rem_euclid(360.0) - 5.0).abs() < 1e-6,
        "ArrowLeft: azimuth {az1} -> {az2}"
    );

    let png = base64_decode(d.call("GET", "/screenshot", None).as_str().unwrap());
    assert!(png.starts_with(b"\x89PNG"), "screenshot is not a PNG");
    let shot = tmp.join("web_client.png");
    std::fs::write(&shot, &png).unwrap();
    println!("screenshot: {}", shot.display());

    // Spectral mode with a library material picked for the editor's selected point renders without an error.
    let seq2 = keyed["seq"].as_u64().unwrap();
    d.js(
        "const m = document.getElementById('mode'); m.value = 'spectral'; m.dispatchEvent(new Event('change'));\
         const p = document.getElementById('tf-material'); p.value = p.options[p.options.length - 1].value;\
         p.dispatchEvent(new Event('change'));",
    );
    let spectral = d.wait_for("a spectral frame", Duration::from_secs(30), |s| {
        (settled_full(s) && s["shownSeq"].as_u64().unwrap_or(0) > seq2) || s["error"].is_string()
    });
    assert_eq!(
        spectral["error"],
        Value::Null,
        "spectral with a library material failed"
    );
    assert_eq!(spectral["last"]["settings"]["mode"], "spectral");
    assert_eq!(spectral["last"]["settings"]["materials"], "request");

    // The transfer-function select offers the presets that suit the dataset (auto for a built-in); choosing one
    // loads it into the editor and renders it, in the spectral mode with materials derived from it.
    let seq_p = spectral["seq"].as_u64().unwrap();
    d.js("const t = document.getElementById('tf'); t.value = 'preset:auto'; t.dispatchEvent(new Event('change'));");
    let preset = d.wait_for("a frame of the auto preset", Duration::from_secs(30), |s| {
        (settled_full(s) && s["shownSeq"].as_u64().unwrap_or(0) > seq_p) || s["error"].is_string()
    });
    assert_eq!(preset["error"], Value::Null, "the auto preset failed");
    assert_eq!(preset["last"]["settings"]["materials"], "transfer_function");
    assert!(
        preset["presets"]["presets"].as_array().is_some_and(|p| !p.is_empty()),
        "the presets were not loaded: {}",
        preset["presets"]
    );
    d.js("const t = document.getElementById('tf'); t.value = ''; t.dispatchEvent(new Event('change'));");
    let spectral = d.wait_for("a spectral frame with the default", Duration::from_secs(30), |s| {
        (settled_full(s) && s["shownSeq"].as_u64().unwrap_or(0) > preset["seq"].as_u64().unwrap_or(0))
            || s["error"].is_string()
    });
    assert_eq!(spectral["error"], Value::Null);

    // Refraction with the dispersion tolerance control: the server reports the tolerance it used.
    let seq3 = spectral["seq"].as_u64().unwrap();
    d.js(
        "const t = document.getElementById('dispersion'); t.value = '1';\
         const m = document.getElementById('mode'); m.value = 'spectral_refractive'; m.dispatchEvent(new Event('change'));",
    );
    let refractive = d.wait_for("a refractive frame", Duration::from_secs(60), |s| {
        (settled_full(s) && s["shownSeq"].as_u64().unwrap_or(0) > seq3) || s["error"].is_string()
    });
    assert_eq!(refractive["error"], Value::Null, "refraction failed");
    assert_eq!(refractive["last"]["settings"]["mode"], "spectral_refractive");
    assert_eq!(refractive["last"]["settings"]["dispersion_tolerance"], 1.0);
    let seq2 = refractive["seq"].as_u64().unwrap();
    choose(&d, "mode", "spectral");
    d.wait_for("a spectral frame again", Duration::from_secs(30), |s| {
        (settled_full(s) && s["shownSeq"].as_u64().unwrap_or(0) > seq2) || s["error"].is_string()
    });

    // A band count the server rejects: its JSON error must reach the page.
    d.js("const b = document.getElementById('bands'); b.value = '99'; b.dispatchEvent(new Event('change'));");
    let err = d.wait_for("the server error on the page", Duration::from_secs(20), |s| {
        s["error"].is_string()
    });
    let text = err["error"].as_str().unwrap();
    assert!(
        text.contains("bands") && (text.contains("422") || text.contains("400")),
        "{text}"
    );
    let shown = d.js("const e = document.getElementById('error'); return e.hidden ? '' : e.textContent;");
    assert_eq!(shown.as_str().unwrap(), text, "the error is not visible");
    let png = base64_decode(d.call("GET", "/screenshot", None).as_str().unwrap());
    let shot = tmp.join("web_client_error.png");
    std::fs::write(&shot, &png).unwrap();
    println!("screenshot: {}", shot.display());
    println!("browser test took {:.1} s", t0.elapsed().as_secs_f64());
}

/// Interaction at the web client's default view size (a 1200x900 window) on every full-size built-in, in RGBA and
/// in spectral mode, with the CPU renderer: previews keep coming during a drag, each smaller than the view, and the
/// full frame of the final camera follows. The preview rate is printed for docs/benchmarks.md (a measurement, not
/// an assertion: timing belongs to benchmarks on this shared machine).
#[test]
fn previews_keep_coming_on_full_size_builtins() {
    if std::env::var("SPECTRAVOL_BROWSER_TESTS").ok().as_deref() != Some("1") {
        eprintln!("\n*** NOTE: the preview-rate browser test did NOT run: set SPECTRAVOL_BROWSER_TESTS=1 ***\n");
        return;
    }
    let _one = ONE_BROWSER_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    let addr = start_server_with(None);
    let d = Driver::start_sized(&tmp, (1200, 900));
    // Moves at 20 per second, faster than previews can come: the rate measures the client and server, not the
    // pointer.
    let (moves, ms) = (40usize, 50u64);
    let drag_s = (moves as u64 * ms) as f64 / 1e3;
    let mut table = Vec::new();
    for dataset in ["head", "cube", "refractive-cube", "convection"] {
        d.call(
            "POST",
            "/url",
            Some(json!({ "url": format!("http://{addr}/?dataset={dataset}") })),
        );
        for mode in ["rgba", "spectral"] {
            let before = d.page_state()["seq"].as_u64().unwrap_or(0);
            d.js(&format!(
                "const m = document.getElementById('mode'); if (m.value !== '{mode}') {{ m.value = '{mode}'; \
                 m.dispatchEvent(new Event('change')); }}"
            ));
            let first = d.wait_for(
                &format!("{dataset} {mode}: a full frame"),
                Duration::from_secs(180),
                |s| {
                    (settled_full(s) && (mode == "rgba" || s["shownSeq"].as_u64().unwrap_or(0) > before))
                        || s["error"].is_string()
                },
            );
            assert_eq!(first["error"], Value::Null, "{dataset} {mode}");
            assert_eq!(first["last"]["settings"]["mode"], mode, "{dataset}");
            let (full_w, full_h) = (
                first["last"]["width"].as_u64().unwrap(),
                first["last"]["height"].as_u64().unwrap(),
            );
            let full_ms = first["last"]["renderTimeMs"].as_f64().unwrap_or(f64::NAN);
            let seq0 = first["seq"].as_u64().unwrap();
            drag(&d, &d.element("#view"), moves, ms);
            let after = d.wait_for(
                &format!("{dataset} {mode}: the frame after the drag"),
                Duration::from_secs(180),
                newer_full_or_error(seq0),
            );
            assert_eq!(
                after["error"],
                Value::Null,
                "{dataset} {mode}: {}",
                state_summary(&after)
            );
            let previews: Vec<&Value> = after["frames"]
                .as_array()
                .unwrap()
                .iter()
                .filter(|f| f["seq"].as_u64().unwrap() > seq0 && f["quality"] == "preview")
                .collect();
            assert!(!previews.is_empty(), "{dataset} {mode}: no previews during the drag");
            for p in &previews {
                assert!(
                    p["width"].as_u64().unwrap() < full_w,
                    "{dataset} {mode}: preview not smaller: {p}"
                );
            }
            assert_eq!(
                after["last"]["azimuth"], after["camera"]["azimuth"],
                "{dataset} {mode}: stale final frame"
            );
            let shown: Vec<f64> = previews.iter().filter_map(|p| p["shownAt"].as_f64()).collect();
            let span_s = (shown[shown.len() - 1] - shown[0]) / 1e3;
            let rate = if span_s > 0.0 {
                (shown.len() - 1) as f64 / span_s
            } else {
                f64::NAN
            };
            let median = |key: &str| {
                let mut v: Vec<f64> = previews.iter().filter_map(|p| p[key].as_f64()).collect();
                v.sort_by(f64::total_cmp);
                v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
            };
            let last = previews[previews.len() - 1];
            table.push(format!(
                "| {dataset} | {mode} | {full_w}x{full_h} | {full_ms:.0} | {}x{} step {} | {:.0} | {} | {rate:.1} |",
                last["width"],
                last["height"],
                last["step"],
                median("renderTimeMs"),
                shown.len(),
            ));
        }
    }
    println!(
        "web client preview rate at the default view (1200x900 window), CPU renderer, full-size built-ins, a {drag_s:.2} s \
         drag of {moves} moves:\n| dataset | mode | view | full frame ms | last preview | preview render ms (median) | \
         previews shown | previews per second |\n|---|---|---|---:|---|---:|---:|---:|\n{}",
        table.join("\n")
    );
}

/// The transfer-function editor in a 1200x900 window, on a built-in and on an uploaded CT (its defaults made from its
/// data, HU presets with library materials): no sideways scrollbar on the panel; a point added and dragged on the
/// editor's canvas gives previews, then a full frame that differs, whose request sends the editor's points; moving the
/// point again gives another new frame; a preset loads into the editor; the spectral mode with a library material
/// picked for a point renders with no error shown.
#[test]
fn web_client_edits_the_transfer_function_in_chromium() {
    if std::env::var("SPECTRAVOL_BROWSER_TESTS").ok().as_deref() != Some("1") {
        eprintln!("\n*** NOTE: the editor's browser test did NOT run: set SPECTRAVOL_BROWSER_TESTS=1 ***\n");
        return;
    }
    let _one = ONE_BROWSER_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    let addr = start_server();
    let ct = upload(
        addr,
        "name=ct&dims=32,32,32&dtype=i16&spacing=1,1,1&units=HU",
        &ct_phantom(32),
    );
    let d = Driver::start_sized(&tmp, (1200, 900));

    for (dataset, preset) in [("head", "preset:auto"), (ct.as_str(), "preset:ct-bone")] {
        d.call(
            "POST",
            "/url",
            Some(json!({ "url": format!("http://{addr}/?dataset={dataset}&maxside=160") })),
        );
        let first = d.wait_for(
            &format!("{dataset}: the first full frame"),
            Duration::from_secs(60),
            |s| settled_full(s) || s["error"].is_string(),
        );
        assert_eq!(first["error"], Value::Null, "{dataset}");
        let (sent, shown) = sent_and_shown_points(&first);
        assert!(!shown.is_empty(), "{dataset}: the editor has no points");
        assert_eq!(sent, shown, "{dataset}: the request does not send the editor's points");

        // No horizontal scrollbar: the panel's content fits its width (and the page's fits the window).
        let widths = d.js(
            "const p = document.getElementById('panel'); const r = document.documentElement;\
             return [p.scrollWidth, p.clientWidth, r.scrollWidth, r.clientWidth];",
        );
        let w: Vec<u64> = widths.as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
        assert!(
            w[0] <= w[1],
            "{dataset}: the panel scrolls sideways: scrollWidth {} > clientWidth {}",
            w[0],
            w[1]
        );
        assert!(
            w[2] <= w[3],
            "{dataset}: the page scrolls sideways: {} > {}",
            w[2],
            w[3]
        );

        // Add a point high up (nearly opaque) left of the middle, and drag it: previews, then a new full frame.
        let editor = d.element("#tf-canvas");
        let hash0 = view_hash(&d);
        let seq0 = first["seq"].as_u64().unwrap();
        let count0 = shown.len();
        drag_on(&d, &editor, (-30, -55), 8, (2, 1));
        let added = d.wait_for(
            &format!("{dataset}: the frame after adding a point"),
            Duration::from_secs(60),
            newer_full_or_error(seq0),
        );
        assert_eq!(added["error"], Value::Null, "{dataset}: adding a point");
        let (sent, shown) = sent_and_shown_points(&added);
        assert_eq!(shown.len(), count0 + 1, "{dataset}: no point was added");
        assert_eq!(sent, shown, "{dataset}: the request does not send the edited points");
        let previews = added["frames"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|f| f["seq"].as_u64().unwrap_or(0) > seq0 && f["quality"] == "preview")
            .count();
        assert!(
            previews > 0,
            "{dataset}: no preview while the point was dragged: {}",
            added["frames"]
        );
        let hash1 = view_hash(&d);
        assert_ne!(
            hash0, hash1,
            "{dataset}: the frame did not change with the transfer function"
        );

        // Move the new point to the right: its value grows and another new frame comes.
        let selected = added["editor"]["selected"].as_u64().unwrap() as usize;
        let value_before = added["editor"]["points"][selected]["value"].as_f64().unwrap();
        let seq1 = added["seq"].as_u64().unwrap();
        drag_on(&d, &editor, selected_point_offset(&d), 5, (8, 0));
        let moved = d.wait_for(
            &format!("{dataset}: the frame after moving the point"),
            Duration::from_secs(60),
            newer_full_or_error(seq1),
        );
        assert_eq!(moved["error"], Value::Null, "{dataset}: moving a point");
        assert_eq!(
            sent_and_shown_points(&moved).1.len(),
            count0 + 1,
            "{dataset}: the drag added a point"
        );
        let value_after = moved["editor"]["points"][moved["editor"]["selected"].as_u64().unwrap() as usize]["value"]
            .as_f64()
            .unwrap();
        assert!(
            value_after > value_before,
            "{dataset}: the point did not move right: {value_before} -> {value_after}"
        );
        let (sent, shown) = sent_and_shown_points(&moved);
        assert_eq!(sent, shown, "{dataset}: the request does not send the moved point");
        assert_ne!(
            view_hash(&d),
            hash1,
            "{dataset}: the frame did not change with the moved point"
        );

        // The spectral mode, then a library material for the selected point: the request's materials name it.
        let seq2 = moved["seq"].as_u64().unwrap();
        choose(&d, "mode", "spectral");
        let spectral = d.wait_for(
            &format!("{dataset}: a spectral frame"),
            Duration::from_secs(60),
            newer_full_or_error(seq2),
        );
        assert_eq!(spectral["error"], Value::Null, "{dataset}: spectral");
        assert_eq!(spectral["last"]["settings"]["mode"], "spectral", "{dataset}");
        let hash2 = view_hash(&d);
        let seq3 = spectral["seq"].as_u64().unwrap();
        choose(&d, "tf-material", "bone");
        let material = d.wait_for(
            &format!("{dataset}: a frame with a material"),
            Duration::from_secs(60),
            newer_full_or_error(seq3),
        );
        assert_eq!(material["error"], Value::Null, "{dataset}: spectral with a material");
        assert_eq!(material["last"]["settings"]["materials"], "request", "{dataset}");
        let point = &material["editor"]["points"][material["editor"]["selected"].as_u64().unwrap() as usize];
        assert_eq!(point["material"], "bone", "{dataset}");
        let named: Vec<&Value> = material["lastRequest"]["body"]["materials"]["points"]
            .as_array()
            .map(|a| a.iter().filter(|p| p["material"] == "bone").collect())
            .unwrap_or_default();
        assert!(
            named.iter().any(|p| p["value"] == point["value"]),
            "{dataset}: the request's materials lack the picked one: {}",
            material["lastRequest"]["body"]
        );
        assert_ne!(view_hash(&d), hash2, "{dataset}: the material did not change the frame");

        // A preset loads into the editor (a CT preset with its library materials) and renders in the spectral mode.
        let seq4 = material["seq"].as_u64().unwrap();
        d.js(&format!(
            "const t = document.getElementById('tf'); t.value = '{preset}'; t.dispatchEvent(new Event('change'));"
        ));
        let loaded = d.wait_for(
            &format!("{dataset}: a frame of {preset}"),
            Duration::from_secs(60),
            newer_full_or_error(seq4),
        );
        assert_eq!(loaded["error"], Value::Null, "{dataset}: {preset}");
        assert_eq!(loaded["tfSource"], preset, "{dataset}");
        let (sent, shown) = sent_and_shown_points(&loaded);
        assert_eq!(sent, shown, "{dataset}: {preset}");
        let resolved = loaded["presets"]["presets"]
            .as_array()
            .and_then(|a| {
                a.iter()
                    .find(|p| format!("preset:{}", p["name"].as_str().unwrap_or("")) == preset)
            })
            .cloned()
            .unwrap_or(Value::Null);
        let preset_values: Vec<String> = resolved["transfer_function"]["points"]
            .as_array()
            .map(|a| {
                a.iter()
                    .map(|p| format!("{:.6}", p["value"].as_f64().unwrap_or(f64::NAN)))
                    .collect()
            })
            .unwrap_or_default();
        assert!(
            !preset_values.is_empty(),
            "{dataset}: {preset} is not in the presets: {}",
            loaded["presets"]
        );
        assert!(
            preset_values
                .iter()
                .all(|v| shown.iter().any(|p| p.starts_with(&format!("{v} ")))),
            "{dataset}: the editor does not hold {preset}'s points: {shown:?}"
        );
        let has_materials = resolved["materials"].is_object();
        assert_eq!(
            loaded["last"]["settings"]["materials"],
            if has_materials { "request" } else { "transfer_function" },
            "{dataset}: {preset}"
        );
        let shown_error = d.js("const e = document.getElementById('error'); return e.hidden ? '' : e.textContent;");
        assert_eq!(shown_error, "", "{dataset}: an error is shown");

        let png = base64_decode(d.call("GET", "/screenshot", None).as_str().unwrap());
        let shot = tmp.join(format!(
            "web_client_editor_{}.png",
            if dataset == "head" { "builtin" } else { "upload" }
        ));
        std::fs::write(&shot, &png).unwrap();
        println!("screenshot: {}", shot.display());
    }
}

/// Drags the range input `css` (scrolled into view first: pointer actions do not scroll) from its middle by `moves`
/// moves of `dx` CSS pixels.
fn drag_slider(d: &Driver, css: &str, moves: usize, dx: i64) {
    d.js(&format!(
        "document.querySelector('{css}').scrollIntoView({{ block: 'center', inline: 'nearest' }});"
    ));
    drag_on(d, &d.element(css), (0, 0), moves, (dx, 0));
}

/// The error the page shows, "" when none.
fn shown_error(d: &Driver) -> String {
    d.js("const e = document.getElementById('error'); return e.hidden ? '' : e.textContent;")
        .as_str()
        .unwrap_or("")
        .to_string()
}

/// The style, isosurface and lighting controls on the built-in head in a 1200x900 window: the isosurface style,
/// a light from the upper left and shadows, the iso value dragged and a lighting slider dragged each give a new,
/// different frame whose request carries the fields, with no error shown and no sideways scroll on the panel; the
/// refractive mode keeps the surface styles, with the head's own materials (every index 1) and once a material
/// bends light (BK7: the surfaces are found along the refracted paths), sending the style, the isosurfaces and the
/// shadows as the other modes do; and the spectral mode keeps the chosen style with the surfaces' library materials.
#[test]
fn web_client_renders_isosurfaces_and_lighting_in_chromium() {
    if std::env::var("SPECTRAVOL_BROWSER_TESTS").ok().as_deref() != Some("1") {
        eprintln!(
            "\n*** NOTE: the isosurface and lighting browser test did NOT run: set SPECTRAVOL_BROWSER_TESTS=1 ***\n"
        );
        return;
    }
    let _one = ONE_BROWSER_AT_A_TIME.lock().unwrap_or_else(|e| e.into_inner());
    let tmp = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    let addr = start_server();
    let d = Driver::start_sized(&tmp, (1200, 900));
    d.call(
        "POST",
        "/url",
        Some(json!({ "url": format!("http://{addr}/?dataset=head&maxside=160") })),
    );
    let first = d.wait_for("the first full frame", Duration::from_secs(60), |s| {
        settled_full(s) || s["error"].is_string()
    });
    assert_eq!(first["error"], Value::Null);
    // The volume style at the defaults: the request has none of the new fields, the controls show the head's own
    // isosurfaces (skin over bone), and the surface controls are off.
    let body = &first["lastRequest"]["body"];
    for key in ["style", "isosurfaces", "lighting"] {
        assert!(body.get(key).is_none(), "{key} sent at its default: {body}");
    }
    assert_eq!(first["last"]["settings"]["style"], "volume");
    let isos = first["surfaces"]["isosurfaces"].as_array().cloned().unwrap_or_default();
    let listed = first["meta"]["default_isosurfaces"]
        .as_array()
        .cloned()
        .unwrap_or_default();
    assert_eq!(isos.len(), 2, "the head's isosurfaces: {}", first["surfaces"]);
    assert_eq!(
        isos.iter().map(|s| s["value"].clone()).collect::<Vec<_>>(),
        listed.iter().map(|s| s["value"].clone()).collect::<Vec<_>>(),
        "the controls do not show the dataset's default isosurfaces"
    );
    assert_eq!(isos[0]["material"], "skin");
    assert_eq!(isos[1]["material"], "bone");
    let disabled = |id: &str| d.js(&format!("return document.getElementById('{id}').disabled;")) == json!(true);
    assert!(
        disabled("iso-editor") && disabled("shadows"),
        "surface controls enabled in the volume style"
    );

    // The isosurface style: the dataset's surfaces (none sent), a new frame.
    let hash0 = view_hash(&d);
    let seq0 = first["seq"].as_u64().unwrap();
    d.js("const s = document.getElementById('style'); s.value = 'isosurface'; s.dispatchEvent(new Event('change'));");
    let iso = d.wait_for(
        "an isosurface frame",
        Duration::from_secs(60),
        newer_full_or_error(seq0),
    );
    assert_eq!(iso["error"], Value::Null, "isosurface style");
    assert_eq!(iso["lastRequest"]["body"]["style"], "isosurface");
    assert!(
        iso["lastRequest"]["body"].get("isosurfaces").is_none(),
        "the defaults were sent"
    );
    assert_eq!(iso["last"]["settings"]["style"], "isosurface");
    assert_eq!(iso["last"]["settings"]["isosurfaces"], 2);
    assert!(
        !disabled("iso-editor") && !disabled("shadows"),
        "surface controls off in the isosurface style"
    );
    let hash1 = view_hash(&d);
    assert_ne!(hash0, hash1, "the isosurface style did not change the frame");

    // A light from the upper left (view space), then shadows.
    let seq1 = iso["seq"].as_u64().unwrap();
    d.js(
        "const s = document.getElementById('light-dir'); s.value = 'upper-left'; s.dispatchEvent(new Event('change'));",
    );
    let lit = d.wait_for(
        "a frame lit from the upper left",
        Duration::from_secs(60),
        newer_full_or_error(seq1),
    );
    assert_eq!(lit["error"], Value::Null, "upper-left light");
    let light = &lit["lastRequest"]["body"]["lighting"]["light"];
    let dir: Vec<f64> = light["direction"]
        .as_array()
        .map(|a| a.iter().filter_map(Value::as_f64).collect())
        .unwrap_or_default();
    assert!(
        dir.len() == 3 && dir[0] < 0.0 && dir[1] > 0.0 && dir[2] > 0.0,
        "not a view-space light from the upper left: {light}"
    );
    assert!(light.get("space").is_none(), "view space is the default: {light}");
    let hash2 = view_hash(&d);
    assert_ne!(hash1, hash2, "the light's direction did not change the frame");

    let seq2 = lit["seq"].as_u64().unwrap();
    d.call("POST", &format!("/element/{}/click", d.element("#shadows")), None);
    let shadowed = d.wait_for(
        "a frame with shadows",
        Duration::from_secs(60),
        newer_full_or_error(seq2),
    );
    assert_eq!(shadowed["error"], Value::Null, "shadows");
    assert_eq!(shadowed["lastRequest"]["body"]["lighting"]["shadows"], true);
    assert_eq!(shadowed["lastRequest"]["body"]["style"], "isosurface");
    let hash3 = view_hash(&d);
    assert_ne!(hash2, hash3, "shadows did not change the frame");

    // The panel, with every surface control enabled, does not scroll sideways.
    let widths = d.js(
        "const p = document.getElementById('panel'); const r = document.documentElement;\
         return [p.scrollWidth, p.clientWidth, r.scrollWidth, r.clientWidth];",
    );
    let w: Vec<u64> = widths.as_array().unwrap().iter().map(|v| v.as_u64().unwrap()).collect();
    assert!(w[0] <= w[1], "the panel scrolls sideways: {w:?}");
    assert!(w[2] <= w[3], "the page scrolls sideways: {w:?}");

    // Drag the selected surface's iso value: previews, then a full frame that sends the surfaces with the new value.
    let selected = shadowed["surfaces"]["selected"].as_u64().unwrap() as usize;
    let value0 = shadowed["surfaces"]["isosurfaces"][selected]["value"].as_f64().unwrap();
    let seq3 = shadowed["seq"].as_u64().unwrap();
    drag_slider(&d, "#iso-value", 6, 8);
    let moved = d.wait_for(
        "the frame after moving the iso value",
        Duration::from_secs(60),
        newer_full_or_error(seq3),
    );
    assert_eq!(moved["error"], Value::Null, "moving the iso value");
    let value1 = moved["surfaces"]["isosurfaces"][selected]["value"].as_f64().unwrap();
    assert!(
        (value1 - value0).abs() > 1e-3,
        "the iso value did not move: {value0} -> {value1}"
    );
    let sent = &moved["lastRequest"]["body"]["isosurfaces"];
    assert_eq!(
        sent.as_array().map(Vec::len),
        Some(2),
        "the request lacks the surfaces: {}",
        moved["lastRequest"]["body"]
    );
    assert!(
        (sent[selected]["value"].as_f64().unwrap() - value1).abs() < 1e-9,
        "the request does not send the value shown: {sent}"
    );
    assert!(sent[0].get("material").is_none(), "a material sent in RGBA: {sent}");
    assert_eq!(moved["lastRequest"]["body"]["lighting"]["shadows"], true);
    let previews = moved["frames"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|f| f["seq"].as_u64().unwrap_or(0) > seq3 && f["quality"] == "preview")
        .count();
    assert!(previews > 0, "no preview while the iso value was dragged");
    let hash4 = view_hash(&d);
    assert_ne!(hash3, hash4, "the iso value did not change the frame");

    // Drag the ambient slider: a new frame whose lighting has the ambient shown.
    let seq4 = moved["seq"].as_u64().unwrap();
    drag_slider(&d, "#ambient", 4, 6);
    let ambient = d.wait_for(
        "the frame after the ambient slider",
        Duration::from_secs(60),
        newer_full_or_error(seq4),
    );
    assert_eq!(ambient["error"], Value::Null, "ambient");
    let shown = ambient["surfaces"]["lighting"]["ambient"].as_f64().unwrap();
    assert!((shown - 0.1).abs() > 0.05, "the ambient slider did not move: {shown}");
    assert_eq!(
        ambient["lastRequest"]["body"]["lighting"]["ambient"].as_f64(),
        Some(shown),
        "the request does not send the ambient shown: {}",
        ambient["lastRequest"]["body"]
    );
    let hash5 = view_hash(&d);
    assert_ne!(hash4, hash5, "the ambient did not change the frame");
    assert_eq!(shown_error(&d), "", "an error is shown");

    // Refraction with the head's own materials (every index 1, so the paths stay straight): the style stays.
    let seq5 = ambient["seq"].as_u64().unwrap();
    choose(&d, "mode", "spectral_refractive");
    let straight = d.wait_for("a refractive frame", Duration::from_secs(90), newer_full_or_error(seq5));
    assert_eq!(
        straight["error"],
        Value::Null,
        "refraction with the surface controls set"
    );
    assert!(!disabled("style"), "the style select is disabled where nothing bends");
    assert_eq!(d.js("return document.getElementById('style').value;"), "isosurface");
    assert_eq!(straight["lastRequest"]["body"]["style"], "isosurface");
    assert_eq!(straight["last"]["settings"]["style"], "isosurface");
    assert_eq!(straight["last"]["settings"]["mode"], "spectral_refractive");

    // A material that refracts (BK7 on the selected point): the surfaces are found along the bent paths, so the
    // style stays and the request still carries the style, the edited isosurfaces and the shadows.
    let seq5b = straight["seq"].as_u64().unwrap();
    choose(&d, "tf-material", "bk7");
    let refractive = d.wait_for(
        "a refracting frame",
        Duration::from_secs(180),
        newer_full_or_error(seq5b),
    );
    assert_eq!(
        refractive["error"],
        Value::Null,
        "refraction through BK7 with the surface controls set"
    );
    assert!(!disabled("style"), "the style select is disabled with refraction");
    assert_eq!(d.js("return document.getElementById('style').value;"), "isosurface");
    assert!(
        !disabled("shadows") && !disabled("iso-editor"),
        "surface controls disabled with refraction"
    );
    let body = &refractive["lastRequest"]["body"];
    assert_eq!(body["style"], "isosurface", "{body}");
    assert_eq!(
        body["isosurfaces"].as_array().map(Vec::len),
        Some(2),
        "the edited surfaces not sent with refraction: {body}"
    );
    assert_eq!(
        body["lighting"]["shadows"], true,
        "shadows not sent with refraction: {body}"
    );
    assert_eq!(refractive["last"]["settings"]["style"], "isosurface");
    assert_eq!(refractive["last"]["settings"]["mode"], "spectral_refractive");

    // The spectral mode: the isosurface style still, its surfaces with their library materials.
    let seq6 = refractive["seq"].as_u64().unwrap();
    choose(&d, "mode", "spectral");
    let spectral = d.wait_for(
        "a spectral isosurface frame",
        Duration::from_secs(60),
        newer_full_or_error(seq6),
    );
    assert_eq!(spectral["error"], Value::Null, "spectral isosurfaces");
    assert_eq!(spectral["lastRequest"]["body"]["style"], "isosurface");
    assert_eq!(spectral["last"]["settings"]["style"], "isosurface");
    assert_eq!(spectral["lastRequest"]["body"]["isosurfaces"][0]["material"], "skin");
    assert_eq!(spectral["lastRequest"]["body"]["lighting"]["shadows"], true);
    assert_eq!(shown_error(&d), "", "an error is shown");

    let png = base64_decode(d.call("GET", "/screenshot", None).as_str().unwrap());
    let shot = tmp.join("web_client_isosurfaces.png");
    std::fs::write(&shot, &png).unwrap();
    println!("screenshot: {}", shot.display());
}
