//! A minimal WebDriver client over `std::net::TcpStream` (127.0.0.1 only) driving the
//! Debian `chromedriver`, so the browser test needs no extra crate.

pub mod png;

use serde_json::{json, Value};
use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// Paths of the browser and its driver: `EHVA_CHROMIUM` / `EHVA_CHROMEDRIVER`, else the
/// Debian packages' `/usr/bin/chromium` and `/usr/bin/chromedriver`.
pub fn browser_paths() -> (PathBuf, PathBuf) {
    let chromium = std::env::var_os("EHVA_CHROMIUM")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/usr/bin/chromium"));
    let driver = std::env::var_os("EHVA_CHROMEDRIVER")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/usr/bin/chromedriver"));
    (chromium, driver)
}

/// A running chromedriver with one browser session; both end on drop.
pub struct Driver {
    child: Child,
    port: u16,
    session: Option<String>,
}

impl Driver {
    /// Starts chromedriver on a free loopback port and opens a headless Chromium session
    /// with browser logging, a fresh profile in `profile_dir`, and no network services.
    pub fn start(chromium: &Path, driver: &Path, profile_dir: &Path) -> Result<Self, String> {
        let port = {
            let l = TcpListener::bind("127.0.0.1:0").map_err(|e| format!("free port: {e}"))?;
            l.local_addr().map_err(|e| e.to_string())?.port()
        };
        let child = Command::new(driver)
            .arg(format!("--port={port}"))
            .arg("--allowed-ips=127.0.0.1")
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .map_err(|e| format!("starting {}: {e}", driver.display()))?;
        let mut d = Driver {
            child,
            port,
            session: None,
        };
        let t0 = Instant::now();
        loop {
            if let Ok((_, v)) = d.http("GET", "/status", None) {
                if v["value"]["ready"] == json!(true) {
                    break;
                }
            }
            if t0.elapsed() > Duration::from_secs(30) {
                return Err("chromedriver did not become ready in 30 s".into());
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        let caps = json!({
            "capabilities": {
                "alwaysMatch": {
                    "browserName": "chrome",
                    "goog:chromeOptions": {
                        "binary": chromium.to_string_lossy(),
                        "args": [
                            "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                            "--no-first-run", "--disable-background-networking",
                            "--disable-component-update", "--disable-sync",
                            "--disable-dev-shm-usage", "--hide-scrollbars",
                            "--force-device-scale-factor=1",
                            format!("--user-data-dir={}", profile_dir.display()),
                            "--window-size=1280,2000"
                        ]
                    },
                    "goog:loggingPrefs": { "browser": "ALL" },
                    "timeouts": { "pageLoad": 60000, "script": 30000 }
                }
            }
        });
        let (status, v) = d.http("POST", "/session", Some(&caps))?;
        let sid = v["value"]["sessionId"]
            .as_str()
            .ok_or_else(|| format!("new session failed ({status}): {v}"))?
            .to_string();
        d.session = Some(sid);
        Ok(d)
    }

    fn sid(&self) -> &str {
        self.session.as_deref().unwrap_or("")
    }

    /// One WebDriver command on the session; errors carry the driver's message.
    pub fn cmd(&self, method: &str, path: &str, body: Option<Value>) -> Result<Value, String> {
        let (status, v) = self.http(
            method,
            &format!("/session/{}{path}", self.sid()),
            body.as_ref(),
        )?;
        if status != 200 {
            return Err(format!("{method} {path}: HTTP {status}: {}", v["value"]));
        }
        Ok(v["value"].clone())
    }

    pub fn navigate(&self, url: &str) -> Result<(), String> {
        self.cmd("POST", "/url", Some(json!({ "url": url })))
            .map(|_| ())
    }

    pub fn execute(&self, script: &str) -> Result<Value, String> {
        self.cmd(
            "POST",
            "/execute/sync",
            Some(json!({ "script": script, "args": [] })),
        )
    }

    /// Browser console and network log entries since the last call.
    pub fn browser_log(&self) -> Result<Vec<Value>, String> {
        let v = self.cmd("POST", "/se/log", Some(json!({ "type": "browser" })))?;
        Ok(v.as_array().cloned().unwrap_or_default())
    }

    pub fn set_window(&self, w: u32, h: u32) -> Result<(), String> {
        self.cmd(
            "POST",
            "/window/rect",
            Some(json!({ "width": w, "height": h })),
        )
        .map(|_| ())
    }

    /// Viewport screenshot as PNG bytes.
    pub fn screenshot(&self) -> Result<Vec<u8>, String> {
        let v = self.cmd("GET", "/screenshot", None)?;
        base64_decode(v.as_str().ok_or("screenshot: not a string")?)
    }

    fn http(&self, method: &str, path: &str, body: Option<&Value>) -> Result<(u16, Value), String> {
        let mut s =
            TcpStream::connect(("127.0.0.1", self.port)).map_err(|e| format!("connect: {e}"))?;
        s.set_read_timeout(Some(Duration::from_secs(120))).ok();
        s.set_write_timeout(Some(Duration::from_secs(30))).ok();
        let body = body.map(|b| b.to_string()).unwrap_or_default();
        let req = format!(
            "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1:{}\r\nContent-Type: application/json; charset=utf-8\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
            self.port,
            body.len()
        );
        s.write_all(req.as_bytes())
            .map_err(|e| format!("send: {e}"))?;
        // Read the header, then exactly the body (the driver may keep the connection open).
        let mut buf = Vec::new();
        let mut tmp = [0u8; 64 * 1024];
        let split = loop {
            if let Some(p) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
                break p;
            }
            let n = s.read(&mut tmp).map_err(|e| format!("receive: {e}"))?;
            if n == 0 {
                return Err("HTTP: connection closed in the header".into());
            }
            buf.extend_from_slice(&tmp[..n]);
        };
        let head = String::from_utf8_lossy(&buf[..split]).to_string();
        let lower = head.to_ascii_lowercase();
        let status: u16 = head
            .split_whitespace()
            .nth(1)
            .and_then(|c| c.parse().ok())
            .ok_or_else(|| format!("HTTP: bad status line: {head}"))?;
        let mut payload = buf[split + 4..].to_vec();
        let length = lower
            .lines()
            .find_map(|l| l.strip_prefix("content-length:"))
            .and_then(|v| v.trim().parse::<usize>().ok());
        let chunked = lower.contains("transfer-encoding: chunked");
        loop {
            let done = match length {
                Some(n) => payload.len() >= n,
                None if chunked => payload.windows(5).any(|w| w == b"0\r\n\r\n"),
                None => false,
            };
            if done {
                break;
            }
            let n = s.read(&mut tmp).map_err(|e| format!("receive: {e}"))?;
            if n == 0 {
                break;
            }
            payload.extend_from_slice(&tmp[..n]);
        }
        if let Some(n) = length {
            payload.truncate(n);
        } else if chunked {
            payload = dechunk(&payload)?;
        }
        let v: Value = if payload.is_empty() {
            Value::Null
        } else {
            serde_json::from_slice(&payload).map_err(|e| format!("HTTP: bad JSON: {e}"))?
        };
        Ok((status, v))
    }
}

impl Drop for Driver {
    fn drop(&mut self) {
        if self.session.is_some() {
            let _ = self.http("DELETE", &format!("/session/{}", self.sid()), None);
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn dechunk(mut p: &[u8]) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    loop {
        let line_end = p
            .windows(2)
            .position(|w| w == b"\r\n")
            .ok_or("chunked: no size line")?;
        let size_txt = String::from_utf8_lossy(&p[..line_end]);
        let size = usize::from_str_radix(size_txt.split(';').next().unwrap_or("").trim(), 16)
            .map_err(|e| format!("chunked: bad size: {e}"))?;
        p = &p[line_end + 2..];
        if size == 0 {
            return Ok(out);
        }
        out.extend_from_slice(p.get(..size).ok_or("chunked: short chunk")?);
        p = p.get(size + 2..).ok_or("chunked: short chunk")?;
    }
}

pub fn base64_decode(s: &str) -> Result<Vec<u8>, String> {
    let val = |c: u8| -> Option<u32> {
        match c {
            b'A'..=b'Z' => Some((c - b'A') as u32),
            b'a'..=b'z' => Some((c - b'a' + 26) as u32),
            b'0'..=b'9' => Some((c - b'0' + 52) as u32),
            b'+' => Some(62),
            b'/' => Some(63),
            _ => None,
        }
    };
    let mut out = Vec::with_capacity(s.len() * 3 / 4);
    let (mut acc, mut n) = (0u32, 0);
    for &c in s.as_bytes() {
        if c == b'=' || c.is_ascii_whitespace() {
            continue;
        }
        acc = (acc << 6) | val(c).ok_or_else(|| format!("base64: bad byte {c}"))?;
        n += 6;
        if n >= 8 {
            n -= 8;
            out.push((acc >> n) as u8);
            acc &= (1 << n) - 1;
        }
    }
    Ok(out)
}
