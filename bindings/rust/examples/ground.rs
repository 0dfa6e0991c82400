//! An async node, the twin of the C++ test node's `ground` role (cpp/tests/test_node.cpp): its
//! application, on its own thread, sends `ground.cmd` (config `publish`) = MassState(position_m
//! = i, velocity_m_s = sim time in s) at each time of config `at_s`, receives the names of
//! config `subscribe`, and at the end writes {"reason", "seen", "sent_at_ns"} to config
//! `report`. With config `broken = true` (the C++ `broken-ground` role) the application panics
//! at 0.3 s: a node failure. Another config key fails initialize (`config::check_keys`).
use std::time::Duration;

use blacklion::config::check_keys;
use blacklion::pb::blacklion::examples::v1::MassState;
use blacklion::{run_async_node, App, AsyncRouter, Context, Ports, RouterError};
use serde_json::{json, Value};

#[derive(Default)]
struct Ground {
    cfg: Value,
    out: String,
}

impl Ground {
    fn write_report(&self, report: Value) -> Result<(), RouterError> {
        if let Some(path) = self.cfg.get("report").and_then(Value::as_str) {
            std::fs::write(path, report.to_string()).map_err(|e| format!("{path}: {e}"))?;
        }
        Ok(())
    }
}

impl AsyncRouter for Ground {
    fn initialize(&mut self, ctx: &Context, ports: &mut Ports) -> Result<(), RouterError> {
        self.cfg = serde_json::from_str(&ctx.config_json)?;
        let keys = self.cfg.as_object().ok_or("config must be a JSON object")?.keys();
        check_keys(keys, &["at_s", "broken", "publish", "report", "subscribe"])?;
        self.out = self.cfg.get("publish").and_then(Value::as_str).unwrap_or("ground.cmd").into();
        ports.provide::<MassState>(&self.out);
        for n in self.cfg.get("subscribe").and_then(Value::as_array).into_iter().flatten() {
            ports.want::<MassState>(n.as_str().ok_or("config subscribe: not a name")?);
        }
        Ok(())
    }

    fn main(&mut self, app: &App) -> Result<(), RouterError> {
        let minute = Some(Duration::from_secs(60));
        if self.cfg.get("broken").and_then(Value::as_bool).unwrap_or(false) {
            app.wait_until(300_000_000, minute);
            panic!("ground script bug");
        }
        let mut sent = vec![];
        let at = self.cfg.get("at_s").and_then(Value::as_array).cloned().unwrap_or_default();
        for (i, t) in at.iter().enumerate() {
            let t = t.as_f64().ok_or("config at_s: not seconds")?;
            if !app.wait_until((t * 1e9) as i64, minute) {
                break;
            }
            let now = app.sim_time_ns();
            app.send(
                &self.out,
                &MassState { position_m: i as f64, velocity_m_s: now as f64 / 1e9 },
            );
            sent.push(now);
        }
        app.wait_until(1 << 62, minute);
        let mut seen = 0u64;
        while app.poll_inbox().is_some() {
            seen += 1;
        }
        let reason = app.finished().unwrap_or_default();
        self.write_report(json!({"reason": reason, "seen": seen, "sent_at_ns": sent}))
    }
}

fn main() {
    let argv: Vec<String> = std::env::args().skip(1).collect();
    std::process::exit(run_async_node(&mut Ground::default(), &argv));
}
