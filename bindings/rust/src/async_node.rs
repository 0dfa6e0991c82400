//! Async nodes (docs/writing-a-node.md, "Async nodes"): the application, an [`AsyncRouter`]'s
//! `main`, runs on the calling thread while the Delegate runs on a thread of its own; they meet
//! in the thread-safe queues of an [`App`]. The twin of the C++ `AsyncRouter`
//! (cpp/include/blacklion/router.hpp) and of the Python one (src/blacklion/router.py).
//!
//! On the wire an async node is a sync node. What the application [`App::send`]s goes out at
//! the next tick's publish step; what arrives is in [`App::poll_inbox`]. **Lock-step** (the
//! default): after each step the Delegate waits, before its Tock, until the application is
//! idle — blocked in [`App::wait_until`] for a later time, or returned from `main` — so a
//! scripted application sends in the same tick on every run.
use std::collections::VecDeque;
use std::panic::{self, AssertUnwindSafe};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use crate::core::{Message, Publication};
use crate::router::{Context, Ports, Router, RouterError};

/// The node-specific code of an async node (`kind = "async"`; run it with
/// [`run_async_node`](crate::run_async_node)).
///
/// The Delegate calls `initialize` on its thread; once it has returned, `main` runs on the
/// calling thread with the [`App`] it talks to the run through. An error returned by `main`, or
/// a panic in it, is a node failure: the Delegate's next publish or step fails with "the
/// application failed: ...", the node sends `Error{NODE_FAILURE}` naming it and exits 1.
/// When the run ends first (finished or aborted), [`App::wait_until`] returns false and
/// [`App::finished`] holds the reason, so `main` can return.
pub trait AsyncRouter: Send {
    /// Set up from the scenario's config; declare what the node provides and wants in `ports`.
    /// On the Delegate's thread, before `main` starts.
    fn initialize(&mut self, _ctx: &Context, _ports: &mut Ports) -> Result<(), RouterError> {
        Ok(())
    }

    /// The application. Default: nothing (the node only relays [`App::send`] and the inbox).
    fn main(&mut self, _app: &App) -> Result<(), RouterError> {
        Ok(())
    }

    /// Lock-step (default true): each step waits for the application to go idle before the
    /// Tock. Off for an application driven by a person or the wall clock.
    fn lockstep(&self) -> bool {
        true
    }

    /// How long a step waits for the application to go idle before it logs a warning and Tocks
    /// anyway (default 5 s); keep it below the scenario's `tock_timeout`.
    fn idle_wait(&self) -> Duration {
        Duration::from_secs(5)
    }
}

#[derive(Default)]
struct State {
    outbox: VecDeque<Publication>,
    inbox: VecDeque<Message>,
    sim_time_ns: i64,
    finished: Option<String>,
    app_running: bool,
    app_error: Option<String>,
    waiting_for: Option<i64>,
    initialized: bool,
    ended: bool,
}

impl State {
    fn idle(&self) -> bool {
        !self.app_running || self.waiting_for.is_some_and(|t| t > self.sim_time_ns)
    }

    fn app_failed(&self) -> Result<(), RouterError> {
        match &self.app_error {
            Some(e) => Err(format!("the application failed: {e}").into()),
            None => Ok(()),
        }
    }
}

#[derive(Default)]
struct Shared {
    mu: Mutex<State>,
    cv: Condvar,
}

/// The application's side of an async node: thread-safe, and cheap to clone (one shared
/// state), so the application may hand it to threads of its own.
#[derive(Clone, Default)]
pub struct App {
    shared: Arc<Shared>,
}

impl App {
    fn lock(&self) -> MutexGuard<'_, State> {
        // a panic never happens while the state is locked: a poisoned lock is still consistent
        self.shared.mu.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Queues a message; it is published at the next tick's publish step.
    pub fn send<M: prost::Message + prost::Name>(&self, name: &str, m: &M) {
        self.send_publication(Publication::of(name, m));
    }

    /// The same for a payload serialized already.
    pub fn send_publication(&self, p: Publication) {
        self.lock().outbox.push_back(p);
    }

    /// The next received message, if any (never blocks).
    pub fn poll_inbox(&self) -> Option<Message> {
        self.lock().inbox.pop_front()
    }

    /// True if no received message waits in the inbox.
    pub fn inbox_empty(&self) -> bool {
        self.lock().inbox.is_empty()
    }

    /// Blocks until sim time reaches `t_ns`: true; false if the run finished first or
    /// `timeout` (None: no limit) passed. In lock-step mode block only here.
    pub fn wait_until(&self, t_ns: i64, timeout: Option<Duration>) -> bool {
        let mut s = self.lock();
        s.waiting_for = Some(t_ns);
        self.shared.cv.notify_all();
        let waiting = |s: &mut State| s.sim_time_ns < t_ns && s.finished.is_none();
        s = match timeout {
            None => self.shared.cv.wait_while(s, waiting).unwrap_or_else(|e| e.into_inner()),
            Some(d) => {
                let deadline = Instant::now().checked_add(d);
                loop {
                    if !waiting(&mut s) {
                        break s;
                    }
                    let left = match deadline {
                        Some(end) => end.saturating_duration_since(Instant::now()),
                        None => Duration::from_secs(3600),
                    };
                    if left.is_zero() {
                        break s;
                    }
                    s = self.shared.cv.wait_timeout(s, left).unwrap_or_else(|e| e.into_inner()).0;
                }
            }
        };
        s.waiting_for = None;
        s.sim_time_ns >= t_ns
    }

    /// Sim time reached: the run's start time once `initialize` has returned, then `t + dt`
    /// after each step.
    pub fn sim_time_ns(&self) -> i64 {
        self.lock().sim_time_ns
    }

    /// None while the run goes on, then the finish reason ("completed", "aborted: ...").
    pub fn finished(&self) -> Option<String> {
        self.lock().finished.clone()
    }

    /// Waits until `initialize` has returned (true) or the Delegate has ended first (false).
    fn wait_initialized(&self) -> bool {
        let s = self.lock();
        let s = self
            .shared
            .cv
            .wait_while(s, |s| !s.initialized && !s.ended)
            .unwrap_or_else(|e| e.into_inner());
        s.initialized
    }
}

/// The Router the Delegate runs for an async node: the Delegate's side of the queues.
struct Bridge<'a, 'u> {
    ports: Ports,
    app: App,
    user: &'a Mutex<&'u mut dyn AsyncRouter>,
    lockstep: bool,
    idle_wait: Duration,
}

impl Router for Bridge<'_, '_> {
    fn ports(&mut self) -> &mut Ports {
        &mut self.ports
    }

    fn initialize(&mut self, ctx: &Context) -> Result<(), RouterError> {
        {
            let mut user = self.user.lock().map_err(|_| "the application panicked")?;
            user.initialize(ctx, &mut self.ports)?;
        }
        let mut s = self.app.lock();
        s.sim_time_ns = ctx.start_time_ns;
        s.initialized = true;
        self.app.shared.cv.notify_all();
        Ok(())
    }

    fn route_out(&mut self, _t_ns: i64) -> Result<Vec<Publication>, RouterError> {
        let mut s = self.app.lock();
        s.app_failed()?;
        Ok(s.outbox.drain(..).collect())
    }

    fn route_in(&mut self, m: &Message) -> Result<(), RouterError> {
        self.app.lock().inbox.push_back(m.clone());
        Ok(())
    }

    fn step(&mut self, t_ns: i64, dt_ns: i64) -> Result<(), RouterError> {
        let mut s = self.app.lock();
        s.sim_time_ns = t_ns + dt_ns;
        self.app.shared.cv.notify_all();
        if self.lockstep {
            let (g, r) = self
                .app
                .shared
                .cv
                .wait_timeout_while(s, self.idle_wait, |s| !s.idle())
                .unwrap_or_else(|e| e.into_inner());
            s = g;
            if r.timed_out() && !s.idle() {
                eprintln!(
                    "warning: application not idle {} ms after t={} ns; tocking anyway \
                     (lock-step lost)",
                    self.idle_wait.as_millis(),
                    s.sim_time_ns
                );
            }
        }
        s.app_failed()
    }

    fn finish(&mut self, reason: &str) {
        let mut s = self.app.lock();
        s.finished = Some(reason.to_string());
        self.app.shared.cv.notify_all();
    }
}

/// Marks the Delegate's end even if its thread panics: `main` is never left waiting.
struct Ended(App);

impl Drop for Ended {
    fn drop(&mut self) {
        let mut s = self.0.lock();
        s.ended = true;
        if s.finished.is_none() {
            s.finished = Some("aborted: the Delegate ended".into());
        }
        self.0.shared.cv.notify_all();
    }
}

/// The text of a panic's payload.
fn panic_text(p: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = p.downcast_ref::<&str>() {
        s.to_string()
    } else if let Some(s) = p.downcast_ref::<String>() {
        s.clone()
    } else {
        "a panic without a message".into()
    }
}

/// Runs an async node: `delegate` (the Delegate's loop around the Router it is given, returning
/// the exit code) on a thread of its own, the application's `main` on this thread once
/// `initialize` has returned; then waits for the Delegate's end and returns its exit code.
pub(crate) fn run_with<F>(user: &mut dyn AsyncRouter, name: &str, delegate: F) -> i32
where
    F: FnOnce(&mut dyn Router) -> i32 + Send,
{
    let app = App::default();
    app.lock().app_running = true;
    let (lockstep, idle_wait) = (user.lockstep(), user.idle_wait());
    let user = Mutex::new(user);
    std::thread::scope(|scope| {
        let d = {
            let (app, user) = (app.clone(), &user);
            std::thread::Builder::new()
                .name("blacklion-delegate".into())
                .spawn_scoped(scope, move || {
                    let _ended = Ended(app.clone());
                    let mut bridge =
                        Bridge { ports: Ports::default(), app, user, lockstep, idle_wait };
                    delegate(&mut bridge)
                })
                .expect("a thread for the Delegate")
        };
        if app.wait_initialized() {
            let mut u = user.lock().unwrap_or_else(|e| e.into_inner());
            let failure = match panic::catch_unwind(AssertUnwindSafe(|| u.main(&app))) {
                Ok(Ok(())) => None,
                Ok(Err(e)) => Some(e.to_string()),
                Err(p) => Some(format!("main() panicked: {}", panic_text(p.as_ref()))),
            };
            if let Some(e) = &failure {
                eprintln!("[{name}] ERROR: application main() failed: {e}");
            }
            app.lock().app_error = failure;
        }
        {
            let mut s = app.lock();
            s.app_running = false;
            app.shared.cv.notify_all();
        }
        d.join().unwrap_or(crate::delegate::EXIT_NODE_FAILURE)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pb::blacklion::examples::v1::MassState;

    const DT: i64 = 10_000_000;

    fn ctx() -> Context {
        Context { name: "g".into(), config_json: "{}".into(), ticks: 100, ..Default::default() }
    }

    /// A scripted ground: sends at each `at` (ns) the sim time it saw; counts its inbox at the
    /// end; `fail_at` panics at that time.
    #[derive(Default)]
    struct Script {
        at: Vec<i64>,
        fail_at: Option<i64>,
        fail_with_error: bool,
        wait_timeout: Option<Duration>,
        sent_at: Vec<i64>,
        waits: Vec<bool>,
        seen: usize,
        reason: Option<String>,
    }

    impl AsyncRouter for Script {
        fn initialize(&mut self, _ctx: &Context, ports: &mut Ports) -> Result<(), RouterError> {
            ports.provide::<MassState>("g.cmd");
            ports.want::<MassState>("m1.state");
            Ok(())
        }

        fn main(&mut self, app: &App) -> Result<(), RouterError> {
            if let Some(t) = self.fail_at {
                app.wait_until(t, None);
                if self.fail_with_error {
                    return Err("ground script error".into());
                }
                panic!("ground script bug");
            }
            for (i, &t) in self.at.clone().iter().enumerate() {
                let ok = app.wait_until(t, self.wait_timeout);
                self.waits.push(ok);
                if !ok {
                    break;
                }
                let now = app.sim_time_ns();
                app.send("g.cmd", &MassState { position_m: i as f64, velocity_m_s: now as f64 });
                self.sent_at.push(now);
            }
            self.waits.push(app.wait_until(i64::MAX, None));
            while app.poll_inbox().is_some() {
                self.seen += 1;
            }
            self.reason = app.finished();
            Ok(())
        }

        fn idle_wait(&self) -> Duration {
            Duration::from_secs(20)
        }
    }

    fn msg(tick: u64) -> Message {
        Message {
            name: "m1.state".into(),
            publisher: "m1".into(),
            tick,
            sim_time_ns: tick as i64 * DT,
            seq: 0,
            type_name: "blacklion.examples.v1.MassState".into(),
            payload: vec![],
            count: 1,
        }
    }

    /// Drives the Router as a Delegate would (no sockets): initialize, then per tick
    /// route_out -> route_in -> step, finish; returns what each tick published (or the first
    /// error, as the Delegate's exit code 1 and the text in `err`).
    fn drive(
        r: &mut dyn Router,
        ticks: u64,
        out: &Mutex<Vec<(u64, Vec<Publication>)>>,
        err: &Mutex<Option<String>>,
    ) -> i32 {
        let c = ctx();
        let mut run = || -> Result<(), RouterError> {
            r.initialize(&c)?;
            assert_eq!(r.ports().wants.len(), 1);
            for k in 0..ticks {
                let t = k as i64 * DT;
                let p = r.route_out(t)?;
                out.lock().unwrap().push((k, p));
                r.route_in(&msg(k))?;
                r.step(t, DT)?;
            }
            Ok(())
        };
        match run() {
            Ok(()) => {
                r.finish("completed");
                0
            }
            Err(e) => {
                *err.lock().unwrap() = Some(e.to_string());
                r.finish(&format!("aborted: {e}"));
                1
            }
        }
    }

    fn published(out: &Mutex<Vec<(u64, Vec<Publication>)>>) -> Vec<(u64, f64)> {
        out.lock()
            .unwrap()
            .iter()
            .flat_map(|(k, ps)| {
                ps.iter().map(move |p| {
                    use prost::Message as _;
                    (*k, MassState::decode(&p.payload[..]).unwrap().position_m)
                })
            })
            .collect()
    }

    #[test]
    fn lockstep_sends_in_the_tick_after_the_time_is_reached_on_every_run() {
        for _ in 0..20 {
            let mut s = Script { at: vec![3 * DT, 7 * DT], ..Default::default() };
            let (out, err) = (Mutex::new(vec![]), Mutex::new(None));
            let code = run_with(&mut s, "g", |r| drive(r, 10, &out, &err));
            assert_eq!(code, 0, "{:?}", err.lock().unwrap());
            // sim time 0.03 s is reached by tick 2's step: published at tick 3's route_out
            assert_eq!(published(&out), [(3, 0.0), (7, 1.0)]);
            assert_eq!(s.sent_at, [3 * DT, 7 * DT]);
            assert_eq!(s.waits, [true, true, false]);
            assert_eq!(s.seen, 10);
            assert_eq!(s.reason.as_deref(), Some("completed"));
        }
    }

    #[test]
    fn wait_until_is_false_when_the_run_finishes_first() {
        let mut s = Script { at: vec![2 * DT, 50 * DT], ..Default::default() };
        let (out, err) = (Mutex::new(vec![]), Mutex::new(None));
        assert_eq!(run_with(&mut s, "g", |r| drive(r, 5, &out, &err)), 0);
        assert_eq!(s.waits, [true, false, false]);
        assert_eq!(s.sent_at, [2 * DT]);
        assert_eq!(published(&out), [(2, 0.0)]);
        assert_eq!(s.reason.as_deref(), Some("completed"));
    }

    #[test]
    fn wait_until_times_out_false() {
        let app = App::default();
        let t0 = Instant::now();
        assert!(!app.wait_until(DT, Some(Duration::from_millis(50))));
        assert!(t0.elapsed() >= Duration::from_millis(50));
        assert!(app.wait_until(0, Some(Duration::ZERO)));
        assert_eq!(app.finished(), None);
    }

    #[test]
    fn a_panic_in_main_fails_the_next_step_naming_it() {
        let mut s = Script { fail_at: Some(3 * DT), ..Default::default() };
        let (out, err) = (Mutex::new(vec![]), Mutex::new(None));
        assert_eq!(run_with(&mut s, "g", |r| drive(r, 10, &out, &err)), 1);
        let e = err.lock().unwrap().clone().unwrap();
        assert_eq!(e, "the application failed: main() panicked: ground script bug");
        // the step that reached 0.03 s (tick 2) failed: no tick 3
        assert_eq!(out.lock().unwrap().len(), 3);
    }

    #[test]
    fn an_error_returned_by_main_is_a_failure_too() {
        let mut s = Script { fail_at: Some(0), fail_with_error: true, ..Default::default() };
        let (out, err) = (Mutex::new(vec![]), Mutex::new(None));
        assert_eq!(run_with(&mut s, "g", |r| drive(r, 10, &out, &err)), 1);
        let e = err.lock().unwrap().clone().unwrap();
        assert_eq!(e, "the application failed: ground script error");
    }

    #[test]
    fn main_does_not_run_when_the_delegate_ends_before_initialize() {
        let mut s = Script { fail_at: Some(0), ..Default::default() };
        assert_eq!(run_with(&mut s, "g", |_| 4), 4);
        assert!(s.waits.is_empty());
    }

    #[test]
    fn without_lockstep_a_step_never_waits() {
        struct Busy;
        impl AsyncRouter for Busy {
            fn main(&mut self, app: &App) -> Result<(), RouterError> {
                while app.finished().is_none() {
                    std::thread::yield_now(); // busy, never idle
                }
                Ok(())
            }
            fn lockstep(&self) -> bool {
                false
            }
        }
        let t0 = Instant::now();
        let code = run_with(&mut Busy, "g", |r| {
            r.initialize(&ctx()).unwrap();
            for k in 0..100 {
                r.step(k * DT, DT).unwrap();
            }
            r.finish("completed");
            0
        });
        assert_eq!(code, 0);
        assert!(t0.elapsed() < Duration::from_secs(5));
    }

    #[test]
    fn a_busy_application_costs_a_step_idle_wait_then_it_tocks_anyway() {
        struct Slow(Duration);
        impl AsyncRouter for Slow {
            fn main(&mut self, app: &App) -> Result<(), RouterError> {
                while app.finished().is_none() {
                    std::thread::sleep(Duration::from_millis(1)); // not wait_until: not idle
                }
                Ok(())
            }
            fn idle_wait(&self) -> Duration {
                self.0
            }
        }
        let t0 = Instant::now();
        let code = run_with(&mut Slow(Duration::from_millis(100)), "g", |r| {
            r.initialize(&ctx()).unwrap();
            r.step(0, DT).unwrap();
            r.finish("completed");
            0
        });
        assert_eq!(code, 0);
        assert!(t0.elapsed() >= Duration::from_millis(100));
    }
}
