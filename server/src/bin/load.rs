//! Loopback load and soak tests of a real `spectravol serve` process (`scripts/load-test`; figures in
//! docs/reliability.md).
//!
//! - `load`: `--clients` clients (32) send a mix of requests for `--duration-s` seconds (60): renders of the
//!   built-ins in the three modes at small sizes (camera moved every request, so most miss the frame cache),
//!   dataset reads and `/health`. Reports p50/p99 latency, frames per second, answers by status and the server's
//!   RSS before and after. The only error allowed is a 503 with `Retry-After` (the client then waits as told).
//! - `soak`: one client renders `--frames` frames (2000) per mode and renderer after `--warmup` frames (200), the
//!   frame cache off; the server's RSS after the frames must be within `--max-growth` (10%) of the RSS after the
//!   warm-up.
//!
//! The server is the `spectravol` binary next to this one, started on a free loopback port with a temporary
//! store directory and stopped at the end. Exit status 1 when an error other than 503 + Retry-After was seen, or
//! RSS grew beyond the bound.

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpStream};
use std::process::{Child, Command, ExitCode, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

struct Options {
    command: String,
    clients: usize,
    duration: Duration,
    frames: usize,
    warmup: usize,
    max_growth: f64,
    size: u32,
    renderers: Vec<String>,
    modes: Vec<String>,
    server_args: Vec<String>,
}

fn parse_options() -> Result<Options, String> {
    let mut args = std::env::args().skip(1);
    let command = args.next().unwrap_or_else(|| "load".into());
    if command != "load" && command != "soak" {
        return Err(format!("usage: load [load|soak] [options]; got `{command}`"));
    }
    let mut o = Options {
        command,
        clients: 32,
        duration: Duration::from_secs(60),
        frames: 2000,
        warmup: 200,
        max_growth: 0.10,
        size: 48,
        renderers: vec!["gpu".into(), "cpu".into()],
        modes: vec!["rgba".into(), "spectral".into(), "spectral_refractive".into()],
        server_args: Vec::new(),
    };
    while let Some(flag) = args.next() {
        if flag == "--" {
            o.server_args = args.by_ref().collect();
            break;
        }
        let value = args.next().ok_or_else(|| format!("{flag} needs a value"))?;
        let num = |v: &str| v.parse::<f64>().map_err(|_| format!("{flag}: not a number: {v}"));
        match flag.as_str() {
            "--clients" => o.clients = num(&value)? as usize,
            "--duration-s" => o.duration = Duration::from_secs_f64(num(&value)?),
            "--frames" => o.frames = num(&value)? as usize,
            "--warmup" => o.warmup = num(&value)? as usize,
            "--max-growth" => o.max_growth = num(&value)?,
            "--size" => o.size = num(&value)? as u32,
            "--renderers" => o.renderers = value.split(',').map(str::to_string).collect(),
            "--modes" => o.modes = value.split(',').map(str::to_string).collect(),
            other => return Err(format!("unknown option {other}")),
        }
    }
    Ok(o)
}

/// The server under test.
struct Server {
    child: Child,
    addr: SocketAddr,
    store: std::path::PathBuf,
}

impl Server {
    fn start(extra: &[String]) -> Result<Server, String> {
        let exe = std::env::current_exe().map_err(|e| e.to_string())?;
        let bin = exe.with_file_name("spectravol");
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .map_err(|e| e.to_string())?
            .port();
        let addr: SocketAddr = format!("127.0.0.1:{port}").parse().map_err(|e| format!("{e}"))?;
        let store = std::env::temp_dir().join(format!("spectravol-load-{}-{port}", std::process::id()));
        let child = Command::new(&bin)
            .arg("serve")
            .arg("--addr")
            .arg(addr.to_string())
            .arg("--store-dir")
            .arg(&store)
            .args(extra)
            .env("RUST_LOG", std::env::var("RUST_LOG").unwrap_or_else(|_| "warn".into()))
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| format!("cannot start {}: {e}", bin.display()))?;
        let server = Server { child, addr, store };
        let started = Instant::now();
        loop {
            if let Ok(r) = Client::new(addr).and_then(|mut c| c.request("GET", "/health/ready", None)) {
                if r.status == 200 {
                    return Ok(server);
                }
            }
            if started.elapsed() > Duration::from_secs(300) {
                return Err("the server did not become ready within 300 s".into());
            }
            std::thread::sleep(Duration::from_millis(200));
        }
    }

    /// Resident set size in KiB (VmRSS).
    fn rss_kib(&self) -> u64 {
        std::fs::read_to_string(format!("/proc/{}/status", self.child.id()))
            .ok()
            .and_then(|s| {
                s.lines()
                    .find(|l| l.starts_with("VmRSS:"))
                    .and_then(|l| l.split_whitespace().nth(1))
                    .and_then(|v| v.parse().ok())
            })
            .unwrap_or(0)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
        let _ = std::fs::remove_dir_all(&self.store);
    }
}

struct Reply {
    status: u16,
    retry_after: Option<u64>,
    body: Vec<u8>,
}

/// One keep-alive HTTP/1.1 connection (reconnects after a `Connection: close` or an error).
struct Client {
    addr: SocketAddr,
    conn: Option<BufReader<TcpStream>>,
}

impl Client {
    fn new(addr: SocketAddr) -> std::io::Result<Client> {
        Ok(Client { addr, conn: None })
    }

    fn request(&mut self, method: &str, path: &str, json: Option<&str>) -> std::io::Result<Reply> {
        match self.try_request(method, path, json) {
            Ok(r) => Ok(r),
            // A kept-alive connection the server closed meanwhile: once more on a new one.
            Err(_) => {
                self.conn = None;
                self.try_request(method, path, json)
            }
        }
    }

    fn try_request(&mut self, method: &str, path: &str, json: Option<&str>) -> std::io::Result<Reply> {
        if self.conn.is_none() {
            let s = TcpStream::connect(self.addr)?;
            s.set_nodelay(true)?;
            s.set_read_timeout(Some(Duration::from_secs(120)))?;
            self.conn = Some(BufReader::new(s));
        }
        let conn = self
            .conn
            .as_mut()
            .ok_or_else(|| std::io::Error::other("no connection"))?;
        let body = json.unwrap_or("");
        let head = format!(
            "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\nContent-Length: {}\r\n\r\n",
            body.len()
        );
        conn.get_mut().write_all(head.as_bytes())?;
        conn.get_mut().write_all(body.as_bytes())?;
        let mut line = String::new();
        conn.read_line(&mut line)?;
        let status: u16 = line
            .split_whitespace()
            .nth(1)
            .and_then(|s| s.parse().ok())
            .ok_or_else(|| std::io::Error::other(format!("bad status line {line:?}")))?;
        let (mut length, mut retry_after, mut close) = (0usize, None, false);
        loop {
            line.clear();
            conn.read_line(&mut line)?;
            let l = line.trim_end();
            if l.is_empty() {
                break;
            }
            if let Some((name, value)) = l.split_once(':') {
                let (name, value) = (name.trim().to_ascii_lowercase(), value.trim());
                match name.as_str() {
                    "content-length" => length = value.parse().unwrap_or(0),
                    "retry-after" => retry_after = value.parse().ok(),
                    "connection" => close = value.eq_ignore_ascii_case("close"),
                    "transfer-encoding" => return Err(std::io::Error::other("chunked bodies are not read")),
                    _ => {}
                }
            }
        }
        let mut body = vec![0u8; length];
        conn.read_exact(&mut body)?;
        if close {
            self.conn = None;
        }
        Ok(Reply {
            status,
            retry_after,
            body,
        })
    }
}

fn render_body(dataset: &str, mode: &str, renderer: &str, size: u32, azimuth: f64) -> String {
    format!(
        r#"{{"dataset":"{dataset}","width":{size},"height":{size},"mode":"{mode}","bands":8,"renderer":"{renderer}","camera":{{"azimuth_deg":{azimuth:.3},"elevation_deg":20,"distance":2.5}}}}"#
    )
}

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    if sorted.is_empty() {
        return Duration::ZERO;
    }
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

#[derive(Default)]
struct Tally {
    latencies: Vec<Duration>,
    frames: usize,
    statuses: BTreeMap<String, usize>,
    bad: Vec<String>,
}

fn load(o: &Options) -> Result<bool, String> {
    let server = Server::start(&o.server_args)?;
    let addr = server.addr;
    // Warm-up: every request kind once, so that built-ins are generated and pipelines made.
    let mut warm = Client::new(addr).map_err(|e| e.to_string())?;
    for (ds, mode) in [
        ("cube", "rgba"),
        ("head", "spectral"),
        ("refractive-cube", "spectral_refractive"),
    ] {
        let _ = warm.request(
            "POST",
            "/api/v1/render",
            Some(&render_body(ds, mode, "cpu", o.size, 0.0)),
        );
    }
    let rss_before = server.rss_kib();
    let tally = Arc::new(Mutex::new(Tally::default()));
    let started = Instant::now();
    let deadline = started + o.duration;
    let workers: Vec<_> = (0..o.clients)
        .map(|c| {
            let tally = tally.clone();
            let size = o.size;
            std::thread::spawn(move || {
                let Ok(mut client) = Client::new(addr) else { return };
                let mut i = 0usize;
                while Instant::now() < deadline {
                    i += 1;
                    let azimuth = (c * 1000 + i) as f64 * 0.37;
                    let (method, path, body, frame) = match i % 8 {
                        0 => ("GET", "/api/v1/datasets".to_string(), None, false),
                        1 => ("GET", "/health".to_string(), None, false),
                        2 | 5 => (
                            "POST",
                            "/api/v1/render".to_string(),
                            Some(render_body("cube", "rgba", "auto", size, azimuth)),
                            true,
                        ),
                        3 | 6 => (
                            "POST",
                            "/api/v1/render".to_string(),
                            Some(render_body("head", "spectral", "auto", size, azimuth)),
                            true,
                        ),
                        4 => (
                            "POST",
                            "/api/v1/render".to_string(),
                            Some(render_body(
                                "refractive-cube",
                                "spectral_refractive",
                                "auto",
                                size,
                                azimuth,
                            )),
                            true,
                        ),
                        _ => (
                            "GET",
                            format!(
                                "/api/v1/render?dataset=convection&width={size}&height={size}&azimuth={azimuth:.3}"
                            ),
                            None,
                            true,
                        ),
                    };
                    let t = Instant::now();
                    let reply = client.request(method, &path, body.as_deref());
                    let took = t.elapsed();
                    let mut tally = tally.lock().unwrap_or_else(|e| e.into_inner());
                    match reply {
                        Ok(r) => {
                            *tally.statuses.entry(r.status.to_string()).or_default() += 1;
                            if r.status == 200 {
                                tally.latencies.push(took);
                                tally.frames += usize::from(frame);
                            } else if r.status == 503 && r.retry_after.is_some() {
                                let wait = r.retry_after.unwrap_or(1).min(5);
                                drop(tally);
                                std::thread::sleep(Duration::from_secs(wait));
                            } else {
                                let what = format!(
                                    "{method} {path}: {} {}",
                                    r.status,
                                    String::from_utf8_lossy(&r.body).chars().take(200).collect::<String>()
                                );
                                tally.bad.push(what);
                            }
                        }
                        Err(e) => {
                            *tally.statuses.entry("transport error".into()).or_default() += 1;
                            tally.bad.push(format!("{method} {path}: {e}"));
                        }
                    }
                }
            })
        })
        .collect();
    for w in workers {
        let _ = w.join();
    }
    let elapsed = started.elapsed();
    let rss_after = server.rss_kib();
    let mut tally = std::mem::take(&mut *tally.lock().unwrap_or_else(|e| e.into_inner()));
    tally.latencies.sort();
    let answered: usize = tally.statuses.values().sum();
    println!(
        "| clients | seconds | requests | 200 | frames/s | p50 ms | p99 ms | answers by status | errors (not 503 + Retry-After) | RSS before | RSS after |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|");
    println!(
        "| {} | {:.0} | {} | {} | {:.1} | {:.1} | {:.1} | {} | {} | {} MiB | {} MiB |",
        o.clients,
        elapsed.as_secs_f64(),
        answered,
        tally.latencies.len(),
        tally.frames as f64 / elapsed.as_secs_f64(),
        percentile(&tally.latencies, 0.5).as_secs_f64() * 1e3,
        percentile(&tally.latencies, 0.99).as_secs_f64() * 1e3,
        tally
            .statuses
            .iter()
            .map(|(s, n)| format!("{s}: {n}"))
            .collect::<Vec<_>>()
            .join(", "),
        tally.bad.len(),
        rss_before / 1024,
        rss_after / 1024,
    );
    for b in tally.bad.iter().take(10) {
        eprintln!("error: {b}");
    }
    Ok(tally.bad.is_empty())
}

fn soak(o: &Options) -> Result<bool, String> {
    // A variant's first frame on lavapipe includes its shader compilation, which can take a minute on a busy
    // machine: the request timeout is raised for the soak.
    let mut args = ["--frame-cache-bytes", "0", "--request-timeout-s", "600"]
        .map(String::from)
        .to_vec();
    args.extend(o.server_args.iter().cloned());
    let server = Server::start(&args)?;
    let mut client = Client::new(server.addr).map_err(|e| e.to_string())?;
    let health = client.request("GET", "/health", None).map_err(|e| e.to_string())?;
    let health: serde_json::Value = serde_json::from_slice(&health.body).unwrap_or_default();
    println!(
        "adapter: {} ({}), frames of {}x{} px, 8 bands, frame cache off",
        health["adapter"].as_str().unwrap_or("?"),
        health["adapter_kind"].as_str().unwrap_or("?"),
        o.size,
        o.size
    );
    println!();
    println!("| renderer | mode | dataset | frames | ms/frame | RSS after warm-up | RSS after | growth |");
    println!("|---|---|---|---|---|---|---|---|");
    let mut ok = true;
    let mut n = 0usize;
    for renderer in &o.renderers {
        for (mode, dataset) in [
            ("rgba", "cube"),
            ("spectral", "cube"),
            ("spectral_refractive", "refractive-cube"),
        ] {
            if !o.modes.iter().any(|m| m == mode) {
                continue;
            }
            let mut frame = |client: &mut Client| -> Result<(), String> {
                n += 1;
                let body = render_body(dataset, mode, renderer, o.size, n as f64 * 0.37);
                let r = client
                    .request("POST", "/api/v1/render", Some(&body))
                    .map_err(|e| e.to_string())?;
                if r.status != 200 {
                    return Err(format!(
                        "{renderer} {mode}: {} {}",
                        r.status,
                        String::from_utf8_lossy(&r.body)
                    ));
                }
                Ok(())
            };
            for _ in 0..o.warmup {
                frame(&mut client)?;
            }
            let before = server.rss_kib();
            let t = Instant::now();
            for _ in 0..o.frames {
                frame(&mut client)?;
            }
            let ms = t.elapsed().as_secs_f64() * 1e3 / o.frames.max(1) as f64;
            let after = server.rss_kib();
            let growth = after as f64 / before.max(1) as f64 - 1.0;
            ok &= growth <= o.max_growth;
            println!(
                "| {renderer} | {mode} | {dataset} | {} | {ms:.1} | {:.1} MiB | {:.1} MiB | {:+.1}% |",
                o.frames,
                before as f64 / 1024.0,
                after as f64 / 1024.0,
                growth * 100.0
            );
        }
    }
    Ok(ok)
}

fn main() -> ExitCode {
    let result = parse_options().and_then(|o| if o.command == "soak" { soak(&o) } else { load(&o) });
    match result {
        Ok(true) => ExitCode::SUCCESS,
        Ok(false) => {
            eprintln!("load: FAILED (errors other than 503 with Retry-After, or RSS beyond the bound)");
            ExitCode::FAILURE
        }
        Err(e) => {
            eprintln!("load: {e}");
            ExitCode::FAILURE
        }
    }
}
