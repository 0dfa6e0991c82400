//! The Delegate: a node's sockets and its wait loop around a [`Core`]. One control link to the
//! controller (the only address a node needs), then, after Initialize, a PUB to the broker
//! frontend and a SUB at the broker backend (libzmq, through the `zmq` crate).
use std::collections::BTreeMap;
use std::os::fd::RawFd;
use std::sync::atomic::{AtomicI32, Ordering};
use std::time::{Duration, Instant};

use crate::core::{Core, DataResult, Kind, Message, NodeError, Publication};
use crate::link::{ControlLink, StreamLink};
use crate::router::{self, Context, Router};
use crate::v1::{control::Body, Control, ErrorCode, Tick};

/// `FinishDone` sent.
pub const EXIT_OK: i32 = 0;
/// The Router failed; `Error{NODE_FAILURE}` sent.
pub const EXIT_NODE_FAILURE: i32 = 1;
/// Refused, or this node found a protocol error or data loss (and sent `Error`).
pub const EXIT_PROTOCOL: i32 = 2;
/// `Error{RUN_ABORTED|TIMEOUT|CONFLICT}` received.
pub const EXIT_ABORTED: i32 = 3;
/// The controller was silent longer than the connect, idle or heartbeat timeout.
pub const EXIT_CONTROLLER_LOST: i32 = 4;
/// SIGTERM.
pub const EXIT_TERMINATED: i32 = 143;

/// How often the readiness hello is resent until its echo (the first wait; it doubles up to
/// 16 times that, as the Python Delegate's).
pub const PROBE_INTERVAL: Duration = Duration::from_millis(20);

/// A node's CURVE settings: the controller's public key and the node's key pair (Z85).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Curve {
    pub server_public: String,
    pub public: String,
    pub secret: String,
}

/// Options of a Delegate.
#[derive(Clone, Debug)]
pub struct Options {
    /// Sync, Listener, or Async (the Router is then an [`AsyncRouter`](crate::AsyncRouter)'s
    /// side of the queues: see [`run_async_node`](crate::run_async_node)).
    pub kind: Kind,
    /// Wait this long for Welcome (default 30 s).
    pub connect_timeout: Duration,
    /// Register.token and the PLAIN password of PUB and SUB ("" for none).
    pub token: String,
    /// Ask for batched ticks (run_node: unless BLACKLION_BATCHED=0).
    pub batched: bool,
    /// CURVE on every socket (then the control link is libzmq's DEALER).
    pub curve: Option<Curve>,
    /// Speak ZMTP on the control socket itself (run_node: unless BLACKLION_ZMTP=0); off:
    /// libzmq's DEALER.
    pub zmtp: bool,
}

impl Default for Options {
    fn default() -> Options {
        Options {
            kind: Kind::Sync,
            connect_timeout: Duration::from_secs(30),
            token: String::new(),
            batched: true,
            curve: None,
            zmtp: true,
        }
    }
}

/// Why a run ended badly.
enum Failure {
    Node(NodeError),
    Lost(String),
    Router(String),
    Terminated,
}

impl From<NodeError> for Failure {
    fn from(e: NodeError) -> Failure {
        Failure::Node(e)
    }
}

type R<T> = Result<T, Failure>;

enum Event {
    Control(Vec<u8>),
    Data(Vec<Vec<u8>>),
    Nothing,
}

static SIGNAL_PIPE: AtomicI32 = AtomicI32::new(-1);

extern "C" fn on_sigterm(_: libc::c_int) {
    let fd = SIGNAL_PIPE.load(Ordering::Relaxed);
    if fd >= 0 {
        let b = 1u8;
        // SAFETY: write(2) is async-signal-safe; the pipe lives as long as the process.
        unsafe { libc::write(fd, &b as *const u8 as *const libc::c_void, 1) };
    }
}

/// The read end of a pipe that SIGTERM writes to (installed once per process).
fn sigterm_pipe() -> RawFd {
    static READ: std::sync::OnceLock<RawFd> = std::sync::OnceLock::new();
    *READ.get_or_init(|| {
        let mut fds = [-1; 2];
        // SAFETY: plain libc calls on fresh descriptors and a handler that only writes.
        unsafe {
            if libc::pipe(fds.as_mut_ptr()) != 0 {
                return -1;
            }
            for fd in fds {
                libc::fcntl(fd, libc::F_SETFL, libc::O_NONBLOCK);
                libc::fcntl(fd, libc::F_SETFD, libc::FD_CLOEXEC);
            }
            SIGNAL_PIPE.store(fds[1], Ordering::Relaxed);
            let mut sa: libc::sigaction = std::mem::zeroed();
            sa.sa_sigaction = on_sigterm as *const () as usize;
            sa.sa_flags = libc::SA_RESTART;
            libc::sigemptyset(&mut sa.sa_mask);
            libc::sigaction(libc::SIGTERM, &sa, std::ptr::null_mut());
        }
        fds[0]
    })
}

fn terminated(fd: RawFd) -> bool {
    if fd < 0 {
        return false;
    }
    let mut b = 0u8;
    // SAFETY: a non-blocking read of one byte into a local.
    unsafe { libc::read(fd, &mut b as *mut u8 as *mut libc::c_void, 1) == 1 }
}

fn ms(d: Duration) -> i64 {
    (d.as_micros() as i64 + 999) / 1000
}

/// Runs one node's part of a run: the control link, then PUB and SUB.
pub struct Delegate<'r> {
    router: &'r mut dyn Router,
    name: String,
    addr: String,
    opt: Options,
    core: Core,
    ctx: zmq::Context,
    link: Option<ControlLink>,
    pub_: Option<zmq::Socket>,
    sub: Option<zmq::Socket>,
    sig: RawFd,
    hb_interval: Option<Duration>,
    hb_timeout: Duration,
    idle: Duration,
    last_heard: Instant,
    last_sent: Instant,
    ticks: u64,
    matched: BTreeMap<String, String>,
    finish_called: bool,
    /// Why the run ended badly (None if it did not).
    pub error: Option<String>,
}

impl<'r> Delegate<'r> {
    /// A Delegate for `router` named `name` at the control endpoint `addr` (tcp://, ipc://
    /// or unix://).
    pub fn new(
        router: &'r mut dyn Router,
        name: &str,
        addr: &str,
        opt: Options,
    ) -> Result<Delegate<'r>, String> {
        let unix = addr.starts_with("unix://");
        if !unix && !addr.starts_with("tcp://") && !addr.starts_with("ipc://") {
            return Err(format!("controller '{addr}': not a tcp://, ipc:// or unix:// address"));
        }
        if unix && opt.curve.is_some() {
            return Err("a unix:// control link has no CURVE: use tcp or ipc".into());
        }
        let mut core = Core::new(name, opt.kind, opt.batched).map_err(|e| e.msg)?;
        core.language = format!("rust (blacklion {})", env!("CARGO_PKG_VERSION"));
        core.host = hostname();
        core.pid = std::process::id();
        core.heartbeats = true;
        core.token = opt.token.clone();
        let now = Instant::now();
        Ok(Delegate {
            router,
            name: name.into(),
            addr: addr.into(),
            idle: opt.connect_timeout,
            opt,
            core,
            ctx: zmq::Context::new(),
            link: None,
            pub_: None,
            sub: None,
            sig: -1,
            hb_interval: None,
            hb_timeout: Duration::ZERO,
            last_heard: now,
            last_sent: now,
            ticks: 0,
            matched: BTreeMap::new(),
            finish_called: false,
            error: None,
        })
    }

    fn log(&self, level: &str, msg: &str) {
        eprintln!("[{}] {}: {}", self.name, level, msg);
    }

    /// Takes part in one run from registration to Finish; returns the process exit code.
    pub fn run(&mut self) -> i32 {
        self.sig = sigterm_pipe();
        let r = self.connect().and_then(|_| self.main_loop());
        let code = match r {
            Ok(code) => code,
            Err(f) => self.failed(f),
        };
        let gone = code == EXIT_CONTROLLER_LOST || code == EXIT_TERMINATED;
        let linger = if gone { 0 } else { 2000 };
        for s in [self.pub_.take(), self.sub.take()].into_iter().flatten() {
            let _ = s.set_linger(linger);
        }
        if let Some(link) = self.link.take() {
            link.close(if gone { Duration::ZERO } else { Duration::from_millis(200) });
        }
        code
    }

    fn connect(&mut self) -> R<()> {
        let link = if self.opt.curve.is_none()
            && (self.opt.zmtp || self.addr.starts_with("unix://"))
        {
            ControlLink::Stream(
                StreamLink::connect(&self.addr, self.opt.connect_timeout).map_err(Failure::Lost)?,
            )
        } else {
            let d = self.socket(zmq::DEALER)?;
            d.connect(&self.addr)
                .map_err(|e| Failure::Lost(format!("cannot connect to {}: {e}", self.addr)))?;
            ControlLink::Zmq(d, self.addr.clone())
        };
        self.link = Some(link);
        self.last_heard = Instant::now();
        Ok(())
    }

    fn socket(&self, kind: zmq::SocketType) -> R<zmq::Socket> {
        let bug = |e: zmq::Error| Failure::Node(NodeError::bug(format!("libzmq: {e}")));
        let s = self.ctx.socket(kind).map_err(bug)?;
        s.set_linger(2000).map_err(bug)?;
        if let Some(c) = &self.opt.curve {
            let key = |k: &str| {
                zmq::z85_decode(k)
                    .map_err(|_| Failure::Node(NodeError::bug(format!("'{k}' is not a Z85 key"))))
            };
            s.set_curve_serverkey(&key(&c.server_public)?).map_err(bug)?;
            s.set_curve_publickey(&key(&c.public)?).map_err(bug)?;
            s.set_curve_secretkey(&key(&c.secret)?).map_err(bug)?;
        } else if !self.opt.token.is_empty() && kind != zmq::DEALER {
            s.set_plain_username(Some(&self.name)).map_err(bug)?;
            s.set_plain_password(Some(&self.opt.token)).map_err(bug)?;
        }
        Ok(s)
    }

    fn failed(&mut self, f: Failure) -> i32 {
        let (code, finish) = match f {
            Failure::Node(e) => {
                self.error = Some(e.msg.clone());
                let abort = matches!(
                    e.code,
                    ErrorCode::RunAborted | ErrorCode::Timeout | ErrorCode::Conflict
                );
                if e.from_controller && abort {
                    self.log("ERROR", &format!("run aborted by the controller: {}", e.msg));
                    (EXIT_ABORTED, e.msg)
                } else if e.from_controller {
                    self.log("ERROR", &format!("refused by the controller: {}", e.msg));
                    (EXIT_PROTOCOL, e.msg)
                } else if e.code == ErrorCode::NodeFailure {
                    let msg = format!("delegate failed: {}", e.msg);
                    self.log("ERROR", &msg);
                    self.try_send_error(ErrorCode::NodeFailure, &msg);
                    self.error = Some(msg);
                    (EXIT_NODE_FAILURE, e.msg)
                } else {
                    self.log("ERROR", &e.msg);
                    self.try_send_error(e.code, &e.msg);
                    (EXIT_PROTOCOL, e.msg)
                }
            }
            Failure::Lost(msg) => {
                self.log("ERROR", &msg);
                self.error = Some(msg.clone());
                (EXIT_CONTROLLER_LOST, msg)
            }
            Failure::Router(text) => {
                self.log("ERROR", &format!("router failed:\n{text}"));
                self.try_send_error(ErrorCode::NodeFailure, &text);
                self.error = Some(text.clone());
                (EXIT_NODE_FAILURE, text.lines().next().unwrap_or("").to_string())
            }
            Failure::Terminated => {
                self.log("ERROR", "terminated by SIGTERM");
                self.error = Some("terminated".into());
                (EXIT_TERMINATED, "terminated".into())
            }
        };
        self.finish_router(&format!("aborted: {finish}"));
        code
    }

    fn finish_router(&mut self, reason: &str) {
        if !self.finish_called {
            self.finish_called = true;
            self.router.finish(reason);
        }
    }

    fn try_send_error(&mut self, code: ErrorCode, msg: &str) {
        let frame = self.core.error(code, msg);
        if let Some(l) = self.link.as_mut() {
            let _ = l.send(&frame);
        }
    }

    fn send(&mut self, frame: Result<Vec<u8>, NodeError>) -> R<()> {
        let frame = frame?;
        self.link.as_mut().unwrap().send(&frame).map_err(Failure::Lost)?;
        self.last_sent = Instant::now();
        Ok(())
    }

    fn call<T>(&self, where_: &str, r: Result<T, router::RouterError>) -> R<T> {
        r.map_err(|e| Failure::Router(format!("{e}\n  in Router.{where_}")))
    }

    /// Decodes one control frame; None for a heartbeat.
    fn receive(&mut self, b: &[u8]) -> R<Option<Control>> {
        self.last_heard = Instant::now();
        let c = self.core.receive_control(b)?;
        Ok(if matches!(c.body, Some(Body::Heartbeat(_))) { None } else { Some(c) })
    }

    /// Sends a heartbeat when due; gives up a controller gone silent.
    fn keepalive(&mut self) -> R<()> {
        let Some(interval) = self.hb_interval else { return Ok(()) };
        let now = Instant::now();
        if now - self.last_heard > self.hb_timeout && !self.link.as_ref().unwrap().queued() {
            return Err(Failure::Lost(format!(
                "controller at {} silent for {:.1} s (no heartbeat); giving up",
                self.addr,
                (now - self.last_heard).as_secs_f64()
            )));
        }
        if now - self.last_sent >= interval {
            let hb = self.core.heartbeat();
            self.send(hb)?;
        }
        Ok(())
    }

    fn slice(&self, left: Duration) -> Duration {
        match self.hb_interval {
            Some(i) if i < left => i,
            _ => left,
        }
    }

    fn recv_data(&mut self) -> R<Option<Vec<Vec<u8>>>> {
        let Some(sub) = self.sub.as_ref() else { return Ok(None) };
        match sub.recv_multipart(zmq::DONTWAIT) {
            Ok(m) => Ok(Some(m)),
            Err(zmq::Error::EAGAIN) | Err(zmq::Error::EINTR) => Ok(None),
            Err(e) => Err(Failure::Lost(format!("SUB: {e}"))),
        }
    }

    /// A control frame, or a data message (if `with_data`), or nothing within `timeout`.
    /// Control frames come first.
    fn wait(&mut self, timeout: Duration, with_data: bool) -> R<Event> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(b) = self.link.as_mut().unwrap().recv().map_err(Failure::Lost)? {
                return Ok(Event::Control(b));
            }
            if with_data {
                if let Some(f) = self.recv_data()? {
                    return Ok(Event::Data(f));
                }
            }
            let left = deadline.saturating_duration_since(Instant::now());
            let (ctl_ready, sig_ready) = {
                let link = self.link.as_ref().unwrap();
                let mut items = vec![link.poll_item()];
                let sig_at = (self.sig >= 0).then(|| {
                    items.push(zmq::PollItem::from_fd(self.sig, zmq::POLLIN));
                    items.len() - 1
                });
                if with_data {
                    if let Some(sub) = self.sub.as_ref() {
                        items.push(sub.as_poll_item(zmq::POLLIN));
                    }
                }
                let n = match zmq::poll(&mut items, ms(left)) {
                    Ok(n) => n,
                    Err(zmq::Error::EINTR) => 0,
                    Err(e) => return Err(Failure::Lost(format!("poll: {e}"))),
                };
                if n == 0 && left.is_zero() {
                    return Ok(Event::Nothing);
                }
                (items[0].is_readable(), sig_at.is_some_and(|i| items[i].is_readable()))
            };
            if sig_ready && terminated(self.sig) {
                return Err(Failure::Terminated);
            }
            if ctl_ready {
                self.link.as_mut().unwrap().readable();
            }
            let pending = ctl_ready
                || self.link.as_ref().unwrap().queued()
                || (with_data && self.sub_queued());
            if Instant::now() >= deadline && !pending {
                return Ok(Event::Nothing);
            }
        }
    }

    fn sub_queued(&self) -> bool {
        self.sub.as_ref().and_then(|s| s.get_events().ok()).is_some_and(|e| e.contains(zmq::POLLIN))
    }

    /// The next control message (heartbeats absorbed), waiting at most `timeout`.
    fn next(&mut self, timeout: Duration) -> R<Control> {
        let mut deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(Failure::Lost(format!(
                    "controller at {} silent for {:.3} s; giving up",
                    self.addr,
                    timeout.as_secs_f64()
                )));
            }
            if let Event::Control(b) = self.wait(self.slice(left), false)? {
                if let Some(c) = self.receive(&b)? {
                    return Ok(c);
                }
                if self.hb_interval.is_some() {
                    deadline = Instant::now() + timeout; // alive (e.g. halted): wait on
                }
            }
            self.keepalive()?;
        }
    }

    fn main_loop(&mut self) -> R<i32> {
        let reg = self.core.register();
        self.send(reg)?;
        let c = self.next(self.opt.connect_timeout)?;
        let Some(Body::Welcome(w)) = c.body else {
            return Err(NodeError::bad_message("no Welcome").into());
        };
        if w.heartbeat_interval_ms > 0 {
            self.hb_interval = Some(Duration::from_millis(w.heartbeat_interval_ms as u64));
            self.hb_timeout = Duration::from_millis(w.heartbeat_timeout_ms as u64);
        }
        self.idle = self.idle.max(Duration::from_millis(w.idle_timeout_ms as u64));
        let run_id = w.run_id;
        loop {
            let c = self.next(self.idle)?;
            match c.body.unwrap() {
                Body::Initialize(i) => {
                    if i.idle_timeout_ms > 0 {
                        self.idle = Duration::from_millis(i.idle_timeout_ms as u64);
                    }
                    self.connect_data(&i.frontend, &i.backend)?;
                    self.ticks = i.ticks;
                    let ctx = Context {
                        name: self.name.clone(),
                        config_json: i.config_json,
                        run_id: run_id.clone(),
                        dt_ns: i.dt_ns,
                        start_time_ns: i.start_time_ns,
                        ticks: i.ticks,
                        seed: i.seed,
                        first_tick: i.first_tick,
                    };
                    let r = self.router.initialize(&ctx);
                    self.call("initialize", r)?;
                    let done = self.core.initialize_done();
                    self.send(done)?;
                }
                Body::DesiredNamesRequest(_) => {
                    let names: Vec<String> = self.router.ports().wants.keys().cloned().collect();
                    let f = self.core.desired_names(&names);
                    self.send(f)?;
                }
                Body::MatchRequest(m) => self.match_names(&m.names)?,
                Body::ReadyCheck(_) => {
                    self.ready_check()?;
                    let f = self.core.ready_done();
                    self.send(f)?;
                    if self.opt.kind == Kind::Listener {
                        return self.listen();
                    }
                }
                Body::Tick(t) => self.tick(&t)?,
                Body::Inspect(i) => self.inspect(&i)?,
                Body::Finish(f) => {
                    self.finish_router(&f.reason);
                    let f = self.core.finish_done();
                    self.send(f)?;
                    return Ok(EXIT_OK);
                }
                _ => {}
            }
        }
    }

    fn inspect(&mut self, i: &crate::v1::Inspect) -> R<()> {
        let reply = router::inspect(self.router.variables(), i.id, i.op, &i.variable, &i.value);
        let f = self.core.inspect_reply(reply);
        self.send(f)
    }

    fn match_names(&mut self, names: &[String]) -> R<()> {
        let ports = self.router.ports();
        self.matched = names
            .iter()
            .filter_map(|n| ports.provides.get(n).map(|t| (n.clone(), t.clone())))
            .collect();
        let types: Vec<&str> = {
            let mut t: Vec<&str> = self.matched.values().map(|s| s.as_str()).collect();
            t.dedup();
            t
        };
        let fds = if types.is_empty() {
            vec![]
        } else {
            let r = ports.descriptor_set(&types).map_err(|e| e.into());
            self.call("ports (descriptor set)", r)?
        };
        let f = self.core.match_reply(&self.matched, fds);
        self.send(f)
    }

    fn connect_data(&mut self, frontend: &str, backend: &str) -> R<()> {
        let bug = |e: zmq::Error| Failure::Node(NodeError::bug(format!("libzmq: {e}")));
        let p = self.socket(zmq::PUB)?;
        p.set_sndhwm(0).map_err(bug)?; // never drop: a loss would break the lock-step
        p.connect(frontend)
            .map_err(|e| Failure::Lost(format!("cannot connect the PUB to {frontend}: {e}")))?;
        let s = self.socket(zmq::SUB)?;
        s.set_rcvhwm(if self.opt.kind == Kind::Listener { 10000 } else { 0 }).map_err(bug)?;
        s.connect(backend)
            .map_err(|e| Failure::Lost(format!("cannot connect the SUB to {backend}: {e}")))?;
        self.pub_ = Some(p);
        self.sub = Some(s);
        Ok(())
    }

    fn send_frames(&mut self, f: &[Vec<u8>; 2]) -> R<()> {
        let p = self.pub_.as_ref().unwrap();
        p.send(&f[0], zmq::SNDMORE)
            .and_then(|_| p.send(&f[1], 0))
            .map_err(|e| Failure::Lost(format!("publish failed: {e}")))
    }

    /// Proves both data paths: our hello reaches the broker, its echo our SUB.
    fn ready_check(&mut self) -> R<()> {
        if let Some(ms) = env_ms("BLACKLION_INJECT_SUBSCRIBE_DELAY_MS") {
            std::thread::sleep(ms); // test hook: a slow joiner
        }
        let topics = self.core.subscriptions();
        {
            let sub = self.sub.as_ref().unwrap();
            let bug = |e: zmq::Error| Failure::Node(NodeError::bug(format!("libzmq: {e}")));
            for old in self.core.previous_subscriptions() {
                if !topics.contains(old) {
                    sub.set_unsubscribe(old).map_err(bug)?; // after a rematch
                }
            }
            for t in &topics {
                sub.set_subscribe(t).map_err(bug)?;
            }
        }
        let deadline = Instant::now() + self.idle;
        let mut attempt = 0u32;
        while Instant::now() < deadline {
            let hello = self.core.hello(attempt);
            self.send_frames(&hello)?;
            // back off (20, 40, 80 ... 320 ms): many nodes probing must not flood the broker
            let until = Instant::now() + PROBE_INTERVAL * (1 << attempt.min(4));
            attempt += 1;
            loop {
                let left = until.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    break;
                }
                match self.wait(left, true)? {
                    Event::Control(b) => {
                        self.receive(&b)?; // only a heartbeat or an Error can come now
                    }
                    Event::Data(f) => {
                        if self.core.receive_data(&f) == DataResult::Ready {
                            return Ok(());
                        }
                    }
                    Event::Nothing => {}
                }
                self.keepalive()?;
            }
        }
        Err(Failure::Lost(format!(
            "readiness probe not echoed within {:.3} s",
            self.idle.as_secs_f64()
        )))
    }

    fn publish(&mut self, t_ns: i64, k: u64, send: bool) -> R<Vec<[Vec<u8>; 2]>> {
        let r = self.router.route_out(t_ns);
        let out: Vec<Publication> = self.call("route_out", r)?;
        for p in &out {
            if let Some(t) = self.matched.get(&p.name) {
                if *t != p.type_name {
                    return Err(Failure::Router(format!(
                        "'{}' is a {}, matched as {}\n  in Router.route_out",
                        p.name, p.type_name, t
                    )));
                }
            }
        }
        let frames = self.core.publish_tick(&out, k)?;
        if !send {
            return Ok(frames);
        }
        for f in &frames {
            self.send_frames(f)?;
        }
        Ok(vec![])
    }

    fn tick(&mut self, t: &Tick) -> R<()> {
        let t0 = Instant::now();
        let k = t.tick;
        let jitter = env_ms("BLACKLION_INJECT_DELAY_MS");
        if let Some(d) = jitter {
            std::thread::sleep(random_upto(d));
        }
        if self.core.needs_publish(k) {
            self.publish(t.sim_time_ns, k, true)?;
        }
        let msgs = self.tick_data()?;
        if let Some(d) = jitter {
            std::thread::sleep(random_upto(d));
        }
        for p in self.core.take_newly_stale() {
            let names = self.core.stale_publishers().get(&p).cloned().unwrap_or_default();
            let r = self.router.stale(&names, &p);
            self.call("stale", r)?;
        }
        for m in &msgs {
            if let Some(w) = self.router.ports().wants.get(&m.name) {
                if *w != m.type_name {
                    return Err(NodeError::bad_message(format!(
                        "'{}' arrives as '{}', this node expects '{}'",
                        m.name, m.type_name, w
                    ))
                    .into());
                }
            }
            let r = self.router.route_in(m);
            self.call("route_in", r)?;
        }
        let r = self.router.step(t.sim_time_ns, t.dt_ns);
        self.call("step", r)?;
        let mut early = vec![];
        // not async (as the C++ Delegate): the application's sends go out at the next Tick
        let early_publish = self.opt.kind == Kind::Sync;
        if early_publish && !t.hold && !self.core.publish_names().is_empty() && k + 1 < self.ticks {
            // the state after this step is what the next Tick would publish: send it now
            let batched = self.core.batched();
            early = self.publish(t.sim_time_ns + t.dt_ns, k + 1, !batched)?;
        }
        let f = self.core.tock(t0.elapsed().as_nanos() as u64, early);
        self.send(f)
    }

    fn tick_data(&mut self) -> R<Vec<Message>> {
        let deadline = Instant::now() + self.idle;
        loop {
            while let Some(f) = self.recv_data()? {
                self.core.receive_data(&f);
            }
            if let Some(msgs) = self.core.tick_data()? {
                return Ok(msgs);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if left.is_zero() {
                return Err(Failure::Lost(format!(
                    "tick data from {:?} incomplete after {:.3} s",
                    self.core.upstream(),
                    self.idle.as_secs_f64()
                )));
            }
            match self.wait(self.slice(left), true)? {
                Event::Control(b) => {
                    self.receive(&b)?; // only a heartbeat or an Error can come mid-tick
                }
                Event::Data(f) => {
                    self.core.receive_data(&f);
                }
                Event::Nothing => {}
            }
            self.keepalive()?;
        }
    }

    /// A listener after the readiness check: answers each Tick at once, then hands over the
    /// newest message of each name that arrived (in name order), control messages first.
    fn listen(&mut self) -> R<i32> {
        let mut last = Instant::now();
        let mut newest: BTreeMap<String, Message> = BTreeMap::new();
        loop {
            let timeout = self.hb_interval.unwrap_or(self.idle);
            let ev = self.wait(timeout, true)?;
            self.keepalive()?;
            match ev {
                Event::Data(f) => {
                    if let DataResult::Message(m) = self.core.receive_data(&f) {
                        newest.insert(m.name.clone(), m);
                    }
                    for _ in 0..10000 {
                        let Some(f) = self.recv_data()? else { break };
                        if let DataResult::Message(m) = self.core.receive_data(&f) {
                            newest.insert(m.name.clone(), m);
                        }
                    }
                }
                Event::Nothing => {
                    if last.elapsed() > self.idle {
                        return Err(Failure::Lost(format!(
                            "controller at {} silent for {:.3} s",
                            self.addr,
                            self.idle.as_secs_f64()
                        )));
                    }
                }
                Event::Control(b) => {
                    last = Instant::now();
                    if let Some(code) = self.listener_control(&b)? {
                        return Ok(code);
                    }
                }
            }
            // control messages first
            while let Some(b) = self.link.as_mut().unwrap().recv().map_err(Failure::Lost)? {
                last = Instant::now();
                if let Some(code) = self.listener_control(&b)? {
                    return Ok(code);
                }
            }
            for (_, m) in std::mem::take(&mut newest) {
                let r = self.router.route_in(&m);
                self.call("route_in", r)?;
            }
        }
    }

    fn listener_control(&mut self, b: &[u8]) -> R<Option<i32>> {
        let Some(c) = self.receive(b)? else { return Ok(None) };
        match c.body.unwrap() {
            Body::Tick(t) => {
                let f = self.core.tock(0, vec![]);
                self.send(f)?;
                let r = self.router.step(t.sim_time_ns, t.dt_ns);
                self.call("step", r)?;
            }
            Body::MatchRequest(m) => self.match_names(&m.names)?,
            Body::ReadyCheck(_) => {
                self.ready_check()?;
                let f = self.core.ready_done();
                self.send(f)?;
            }
            Body::Inspect(i) => self.inspect(&i)?,
            Body::Finish(f) => {
                self.finish_router(&f.reason);
                let f = self.core.finish_done();
                self.send(f)?;
                return Ok(Some(EXIT_OK));
            }
            _ => {}
        }
        Ok(None)
    }
}

fn env_ms(var: &str) -> Option<Duration> {
    let v: f64 = std::env::var(var).ok()?.trim().parse().ok()?;
    (v > 0.0).then(|| Duration::from_secs_f64(v / 1000.0))
}

/// A random duration in [0, d] (the test hook's jitter; not for anything that matters).
fn random_upto(d: Duration) -> Duration {
    use std::hash::{BuildHasher, Hasher};
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u128(Instant::now().elapsed().as_nanos());
    d.mul_f64((h.finish() >> 11) as f64 / (1u64 << 53) as f64)
}

fn hostname() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: gethostname writes at most buf.len() bytes into buf.
    let r = unsafe { libc::gethostname(buf.as_mut_ptr() as *mut libc::c_char, buf.len()) };
    if r != 0 {
        return String::new();
    }
    let n = buf.iter().position(|&c| c == 0).unwrap_or(buf.len());
    String::from_utf8_lossy(&buf[..n]).into_owned()
}
