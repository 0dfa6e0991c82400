//! blacklion-rust-null-node: the Rust twin of the Python null node (src/blacklion/nodes/null)
//! and of the C++ one (cpp/nodes/null_node.cpp), for the benchmarks (bench/delegates.py).
//!
//! Publishes one blacklion.bench.v1.Blob of `payload_bytes` zero bytes per tick on `publish`
//! ("" = "<node>.out") and receives the names in `subscribe`. Config (Initialize.config_json),
//! with the Python node type's schema and defaults:
//!   {"payload_bytes": 64, "publish": "", "subscribe": []}
//! Scenario:  [[nodes]] name = "r1"  command = ["build/rust/blacklion-rust-null-node"]
//!            config = { subscribe = ["p1.out"] }
use blacklion::config::check_keys;
use blacklion::pb::blacklion::bench::v1::Blob;
use blacklion::{run_node, Context, Message, Ports, Publication, Router, RouterError};

#[derive(Default)]
struct Null {
    ports: Ports,
    publication: Option<Publication>,
    received: u64,
}

impl Router for Null {
    fn ports(&mut self) -> &mut Ports {
        &mut self.ports
    }

    fn initialize(&mut self, ctx: &Context) -> Result<(), RouterError> {
        let v: serde_json::Value = serde_json::from_str(&ctx.config_json)?;
        let cfg = v.as_object().ok_or("config must be a JSON object")?;
        check_keys(cfg.keys(), &["payload_bytes", "publish", "subscribe"])?;
        let mut payload = 64;
        let mut out = String::new();
        for (key, value) in cfg {
            match key.as_str() {
                "payload_bytes" => {
                    payload =
                        value.as_u64().ok_or("config.payload_bytes must be int >= 0")? as usize
                }
                "publish" => out = value.as_str().ok_or("config.publish must be str")?.into(),
                "subscribe" => {
                    for n in value.as_array().ok_or("config.subscribe must be list")? {
                        self.ports.want::<Blob>(n.as_str().ok_or("config.subscribe: names")?);
                    }
                }
                _ => unreachable!("check_keys refused {key}"),
            }
        }
        if out.is_empty() {
            out = format!("{}.out", ctx.name);
        }
        self.ports.provide::<Blob>(&out);
        self.publication = Some(Publication::of(out, &Blob { data: vec![0; payload] }));
        Ok(())
    }

    fn route_out(&mut self, _t_ns: i64) -> Result<Vec<Publication>, RouterError> {
        Ok(self.publication.iter().cloned().collect())
    }

    fn route_in(&mut self, _m: &Message) -> Result<(), RouterError> {
        self.received += 1;
        Ok(())
    }
}

fn main() {
    let argv: Vec<String> = std::env::args().skip(1).collect();
    std::process::exit(run_node(&mut Null::default(), &argv));
}
