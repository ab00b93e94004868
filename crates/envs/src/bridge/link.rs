//! One worker's pipes: frames out, frames in with a timeout, a tail of its stderr.
//!
//! A reader thread turns the worker's stdout into frames on a channel, so a read can time out
//! (a hung worker) and an end of stream is seen as a death. Another thread keeps the last lines
//! of stderr for error messages, and the reasons of the worker's failed-episode lines
//! ([`protocol::FAILED_LINE_PREFIX`](super::protocol::FAILED_LINE_PREFIX)) until they are
//! asked for. [`Launcher`] is how a worker comes to exist: a process ([`ProcessLauncher`]) or
//! anything else that speaks the protocol over a pair of streams.

use std::collections::VecDeque;
use std::ffi::OsString;
use std::io::{BufRead, BufReader, Read, Write};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::protocol::{parse_failed_line, Reply, Request, MAX_FRAME};

/// The streams and control of a started worker.
pub struct Launched {
    pub stdin: Box<dyn Write + Send>,
    pub stdout: Box<dyn Read + Send>,
    pub stderr: Option<Box<dyn Read + Send>>,
    pub control: Box<dyn Control>,
}

/// Control over a started worker.
pub trait Control: Send {
    /// The OS process id, when the worker is a process.
    fn pid(&self) -> Option<u32>;
    /// Ends the worker now (SIGKILL for a process) and reaps it.
    fn kill(&mut self);
    /// How the worker ended, once it has (e.g. `exit status: 3`, `signal: 9 (SIGKILL)`);
    /// waits up to `wait` for it to end.
    fn exit_status(&mut self, wait: Duration) -> Option<String>;
}

/// Starts workers. `index` is the worker's number within its env (for messages only).
pub trait Launcher: Send + Sync {
    fn launch(&self, index: usize) -> Result<Launched, String>;
    /// What is launched, for error messages (e.g. the command line).
    fn describe(&self) -> String;
}

/// Launches `program args…` as a child process with piped stdin, stdout and stderr.
#[derive(Debug, Clone)]
pub struct ProcessLauncher {
    pub program: PathBuf,
    pub args: Vec<OsString>,
    pub env: Vec<(OsString, OsString)>,
}

struct ChildControl(Child);

impl Control for ChildControl {
    fn pid(&self) -> Option<u32> {
        Some(self.0.id())
    }

    fn kill(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }

    fn exit_status(&mut self, wait: Duration) -> Option<String> {
        let until = Instant::now() + wait;
        loop {
            match self.0.try_wait() {
                Ok(Some(st)) => return Some(st.to_string()),
                Ok(None) if Instant::now() < until => std::thread::sleep(Duration::from_millis(5)),
                _ => return None,
            }
        }
    }
}

impl Launcher for ProcessLauncher {
    fn launch(&self, _index: usize) -> Result<Launched, String> {
        let mut cmd = Command::new(&self.program);
        cmd.args(&self.args)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        for (k, v) in &self.env {
            cmd.env(k, v);
        }
        let mut child = cmd
            .spawn()
            .map_err(|e| format!("cannot start {}: {e}", self.describe()))?;
        let stdin = child.stdin.take().expect("piped stdin");
        let stdout = child.stdout.take().expect("piped stdout");
        let stderr = child.stderr.take().expect("piped stderr");
        Ok(Launched {
            stdin: Box::new(stdin),
            stdout: Box::new(stdout),
            stderr: Some(Box::new(stderr)),
            control: Box::new(ChildControl(child)),
        })
    }

    fn describe(&self) -> String {
        let mut s = self.program.display().to_string();
        for a in &self.args {
            s.push(' ');
            s.push_str(&a.to_string_lossy());
        }
        s
    }
}

/// Why an exchange with a worker failed.
#[derive(Debug, Clone, PartialEq)]
pub enum LinkError {
    /// The worker's stdout ended or its stdin broke: it died.
    Dead(String),
    /// No reply within the timeout: it hangs.
    Timeout(Duration),
    /// The stream does not hold protocol frames (e.g. something printed to stdout).
    Garbled(String),
}

impl std::fmt::Display for LinkError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            LinkError::Dead(why) => write!(f, "worker died ({why})"),
            LinkError::Timeout(t) => write!(f, "no reply within {:.1} s", t.as_secs_f64()),
            LinkError::Garbled(why) => write!(f, "garbled reply stream: {why}"),
        }
    }
}

/// The last lines a worker wrote to stderr, and the failed-episode reports not yet taken.
#[derive(Debug, Default)]
struct Tail {
    lines: VecDeque<String>,
    /// (worker slot, reason) of each failed-episode line, oldest first.
    failures: VecDeque<(u32, String)>,
    done: bool,
}

const TAIL_LINES: usize = 25;
const TAIL_LINE_CHARS: usize = 400;
/// Failed-episode reports kept until taken (one per failed step; the bridge takes each at once).
const FAILURES_KEPT: usize = 64;
const FAILURE_CHARS: usize = 2000;

/// `s` cut to at most `max` bytes at a char boundary, with `…` when cut.
fn clip(mut s: String, max: usize) -> String {
    if s.len() > max {
        let mut cut = max;
        while !s.is_char_boundary(cut) {
            cut -= 1;
        }
        s.truncate(cut);
        s.push('…');
    }
    s
}

pub(crate) struct Link {
    stdin: Box<dyn Write + Send>,
    rx: Receiver<Result<Vec<u8>, String>>,
    tail: Arc<Mutex<Tail>>,
    control: Box<dyn Control>,
    _threads: Vec<JoinHandle<()>>,
}

impl Link {
    pub fn new(l: Launched) -> Link {
        let (tx, rx) = mpsc::channel();
        let mut stdout = l.stdout;
        let mut threads = vec![std::thread::spawn(move || loop {
            let mut head = [0u8; 4];
            if stdout.read_exact(&mut head).is_err() {
                return;
            }
            let n = u32::from_le_bytes(head) as usize;
            if n == 0 || n > MAX_FRAME {
                let _ = tx.send(Err(format!(
                    "frame length {n} (bytes {:?} = {:?}); did something print to the worker's stdout?",
                    head,
                    String::from_utf8_lossy(&head)
                )));
                return;
            }
            let mut payload = vec![0u8; n];
            if stdout.read_exact(&mut payload).is_err() {
                return;
            }
            if tx.send(Ok(payload)).is_err() {
                return;
            }
        })];
        let tail = Arc::new(Mutex::new(Tail::default()));
        if let Some(err) = l.stderr {
            let tail = Arc::clone(&tail);
            threads.push(std::thread::spawn(move || {
                let mut r = BufReader::new(err);
                let mut line = Vec::new();
                loop {
                    line.clear();
                    match r.read_until(b'\n', &mut line) {
                        Ok(0) | Err(_) => break,
                        Ok(_) => {
                            let s = String::from_utf8_lossy(&line).trim_end().to_string();
                            let failure = parse_failed_line(&s)
                                .map(|(slot, why)| (slot, clip(why.to_string(), FAILURE_CHARS)));
                            let mut t = tail.lock().expect("tail lock");
                            if t.lines.len() == TAIL_LINES {
                                t.lines.pop_front();
                            }
                            t.lines.push_back(clip(s, TAIL_LINE_CHARS));
                            if let Some(f) = failure {
                                if t.failures.len() == FAILURES_KEPT {
                                    t.failures.pop_front();
                                }
                                t.failures.push_back(f);
                            }
                        }
                    }
                }
                tail.lock().expect("tail lock").done = true;
            }));
        } else {
            tail.lock().expect("tail lock").done = true;
        }
        Link {
            stdin: l.stdin,
            rx,
            tail,
            control: l.control,
            _threads: threads,
        }
    }

    pub fn pid(&self) -> Option<u32> {
        self.control.pid()
    }

    pub fn send(&mut self, req: &Request) -> Result<(), LinkError> {
        let bytes = req.encode_frame();
        self.stdin
            .write_all(&bytes)
            .and_then(|_| self.stdin.flush())
            .map_err(|e| LinkError::Dead(format!("writing to its stdin failed: {e}")))
    }

    pub fn recv(&mut self, timeout: Duration) -> Result<Reply, LinkError> {
        match self.rx.recv_timeout(timeout) {
            Ok(Ok(payload)) => {
                Reply::decode_owned(payload).map_err(|e| LinkError::Garbled(e.to_string()))
            }
            Ok(Err(why)) => Err(LinkError::Garbled(why)),
            Err(RecvTimeoutError::Timeout) => Err(LinkError::Timeout(timeout)),
            Err(RecvTimeoutError::Disconnected) => Err(LinkError::Dead("its stdout closed".into())),
        }
    }

    /// Kills the worker and returns how it ended and the tail of its stderr.
    pub fn kill(&mut self) -> (String, String) {
        let status = self
            .control
            .exit_status(Duration::from_millis(200))
            .unwrap_or_else(|| {
                self.control.kill();
                self.control
                    .exit_status(Duration::from_secs(2))
                    .map(|s| format!("killed by the bridge: {s}"))
                    .unwrap_or_else(|| "killed by the bridge".into())
            });
        (status, self.stderr_tail(Duration::from_millis(500)))
    }

    /// The last stderr lines, waiting up to `wait` for the stream to end (a dead worker's
    /// last words arrive after its stdout closed).
    pub fn stderr_tail(&self, wait: Duration) -> String {
        let until = Instant::now() + wait;
        loop {
            {
                let t = self.tail.lock().expect("tail lock");
                if t.done || Instant::now() >= until {
                    return t.lines.iter().cloned().collect::<Vec<_>>().join("\n");
                }
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// The reason of the oldest failed-episode line for worker slot `slot` not yet taken,
    /// waiting up to `wait` for it (the worker writes it to stderr before its reply to stdout,
    /// but the two streams are read by different threads); `None` if none comes.
    pub fn take_failure(&self, slot: u32, wait: Duration) -> Option<String> {
        let until = Instant::now() + wait;
        loop {
            {
                let mut t = self.tail.lock().expect("tail lock");
                if let Some(k) = t.failures.iter().position(|f| f.0 == slot) {
                    return t.failures.remove(k).map(|f| f.1);
                }
                if t.done || Instant::now() >= until {
                    return None;
                }
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    /// Waits for the worker to end after a `CLOSE` was sent (its `BYE`, then its exit);
    /// kills it if it has not ended by `deadline`.
    pub fn finish(mut self, deadline: Instant) {
        let _ = self
            .rx
            .recv_timeout(deadline.saturating_duration_since(Instant::now()));
        drop(std::mem::replace(
            &mut self.stdin,
            Box::new(std::io::sink()),
        ));
        let left = deadline.saturating_duration_since(Instant::now());
        if self.control.exit_status(left).is_none() {
            self.control.kill();
        }
    }
}
