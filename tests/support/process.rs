//! The server binary as a child process, for tests and benchmarks that
//! must kill it (`tests/crash.rs`) or read its memory apart from the load
//! generator's (`benches/mixed.rs`). It listens on port 0 and reports its
//! address through `--addr-file`.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// How long a start-up may take before the caller is told it failed: a
/// bound so that a broken server fails the run instead of hanging it.
const START_BOUND: Duration = Duration::from_secs(120);

pub struct ServerProcess {
    child: Child,
    pub base: String,
    pub log: PathBuf,
}

impl ServerProcess {
    /// Starts `motiondb serve` on `data_dir`, appending its logs to `log`,
    /// and waits until it has written its address.
    pub async fn start(
        data_dir: &Path,
        log: &Path,
        debounce_ms: u64,
    ) -> Result<ServerProcess, String> {
        Self::start_binary(
            Path::new(env!("CARGO_BIN_EXE_motiondb")),
            data_dir,
            log,
            debounce_ms,
        )
        .await
    }

    /// `start` with another build of the binary (a benchmark comparing two).
    pub async fn start_binary(
        binary: &Path,
        data_dir: &Path,
        log: &Path,
        debounce_ms: u64,
    ) -> Result<ServerProcess, String> {
        let addr_file = data_dir.with_extension("addr");
        let _ = std::fs::remove_file(&addr_file);
        let out = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(log)
            .map_err(|e| format!("log {}: {e}", log.display()))?;
        let err = out.try_clone().map_err(|e| e.to_string())?;
        let child = Command::new(binary)
            .arg("serve")
            .env("MOTIONDB_ADDR", "127.0.0.1:0")
            .env("MOTIONDB_DATA_DIR", data_dir)
            .env("MOTIONDB_ADDR_FILE", &addr_file)
            .env("MOTIONDB_REBUILD_DEBOUNCE_MS", debounce_ms.to_string())
            .env("RUST_LOG", "motiondb=info")
            .env_remove("MOTIONDB_API_KEY")
            .stdin(Stdio::null())
            .stdout(out)
            .stderr(err)
            .spawn()
            .map_err(|e| format!("cannot start {}: {e}", binary.display()))?;
        let mut server = ServerProcess {
            child,
            base: String::new(),
            log: log.to_owned(),
        };
        let started = Instant::now();
        loop {
            if let Ok(text) = std::fs::read_to_string(&addr_file) {
                server.base = format!("http://{}", text.trim());
                return Ok(server);
            }
            if let Ok(Some(status)) = server.child.try_wait() {
                return Err(format!(
                    "the server exited during start-up ({status}); log:\n{}",
                    server.log_tail(40)
                ));
            }
            if started.elapsed() > START_BOUND {
                return Err(format!(
                    "no address file after {START_BOUND:?}; log:\n{}",
                    server.log_tail(40)
                ));
            }
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }

    pub fn pid(&self) -> u32 {
        self.child.id()
    }

    /// SIGKILL, then reap: the data folder's lock is free when this returns.
    pub fn kill(self) {
        drop(self);
    }

    /// Resident memory of the server process in KiB (`VmRSS`).
    pub fn rss_kib(&self) -> Option<u64> {
        self.status_kib("VmRSS:")
    }

    /// The most resident memory the server process has had, in KiB (`VmHWM`).
    pub fn peak_rss_kib(&self) -> Option<u64> {
        self.status_kib("VmHWM:")
    }

    fn status_kib(&self, field: &str) -> Option<u64> {
        let status = std::fs::read_to_string(format!("/proc/{}/status", self.pid())).ok()?;
        let line = status.lines().find(|l| l.starts_with(field))?;
        line.split_whitespace().nth(1)?.parse().ok()
    }

    /// CPU seconds the server process has used so far (user + system).
    pub fn cpu_seconds(&self) -> Option<f64> {
        let stat = std::fs::read_to_string(format!("/proc/{}/stat", self.pid())).ok()?;
        // Fields after the command name, which is in parentheses: utime and
        // stime are the 12th and 13th of them, in clock ticks.
        let rest = &stat[stat.rfind(')')? + 2..];
        let fields: Vec<&str> = rest.split_whitespace().collect();
        let ticks: u64 =
            fields.get(11)?.parse::<u64>().ok()? + fields.get(12)?.parse::<u64>().ok()?;
        // SAFETY: sysconf has no preconditions.
        let hz = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
        (hz > 0).then(|| ticks as f64 / hz as f64)
    }

    pub fn log_tail(&self, lines: usize) -> String {
        let text = std::fs::read_to_string(&self.log).unwrap_or_default();
        let all: Vec<&str> = text.lines().collect();
        all[all.len().saturating_sub(lines)..].join("\n")
    }
}

impl Drop for ServerProcess {
    // SIGKILL and reap; also a panicking test leaves no server behind.
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// A copy of a BVH file that is new to the store but means the same motion:
/// the last value of the last frame gets the digits `0{k}` appended after
/// its decimals (a change below 1e-6), so every `k` gives other bytes.
pub fn variant(bytes: &[u8], k: usize) -> Vec<u8> {
    let end = bytes
        .iter()
        .rposition(|b| !b.is_ascii_whitespace())
        .map_or(0, |i| i + 1);
    let start = bytes[..end]
        .iter()
        .rposition(|b| b.is_ascii_whitespace())
        .map_or(0, |i| i + 1);
    let token = &bytes[start..end];
    // Digits go after the mantissa, before any exponent.
    let mantissa_end = token
        .iter()
        .position(|b| *b == b'e' || *b == b'E')
        .map_or(end, |i| start + i);
    let mut out = bytes[..mantissa_end].to_vec();
    if !token.contains(&b'.') {
        out.push(b'.');
    }
    out.extend_from_slice(format!("0{k}").as_bytes());
    out.extend_from_slice(&bytes[mantissa_end..]);
    out
}
