//! One mass of examples/oscillators as a Rust node: the same arithmetic as oscillator.py,
//! operation for operation (Rust never fuses a multiply-add on its own), so a run with it
//! records the bytes of the all-Python run.
use blacklion::config::check_keys;
use blacklion::pb::blacklion::examples::v1::MassState;
use blacklion::{run_node, Context, Message, Ports, Publication, Router, RouterError, Variable};

struct Params {
    me: String,
    other: String,
    mass_kg: f64,
    k_wall: f64,
    k_couple: f64,
    x0: f64,
    v0: f64,
    substeps: u32,
}

#[derive(Default)]
struct Mass {
    ports: Ports,
    p: Option<Params>,
    out: String,
    x: f64,
    v: f64,
    k_couple: f64,
    x_other: Option<f64>,
}

fn params(config: &str) -> Result<Params, RouterError> {
    let v: serde_json::Value = serde_json::from_str(config).map_err(|e| format!("config: {e}"))?;
    let obj = v.as_object().ok_or("config: not a table")?;
    const KNOWN: [&str; 8] =
        ["me", "other", "mass_kg", "k_wall_n_m", "k_couple_n_m", "x0_m", "v0_m_s", "substeps"];
    // the words of oscillator.py (and of the other languages' twins), every unknown key
    check_keys(obj.keys(), &KNOWN).map_err(|u| {
        let keys: Vec<String> = u.keys.iter().map(|k| format!("'{k}'")).collect();
        format!("unknown oscillator config keys: [{}]", keys.join(", "))
    })?;
    let num = |k: &str, d: f64| -> Result<f64, RouterError> {
        match obj.get(k) {
            None => Ok(d),
            Some(x) => x.as_f64().ok_or_else(|| format!("config {k}: not a number").into()),
        }
    };
    let text = |k: &str, d: &str| -> Result<String, RouterError> {
        match obj.get(k) {
            None => Ok(d.to_string()),
            Some(x) => Ok(x.as_str().ok_or(format!("config {k}: not a string"))?.to_string()),
        }
    };
    let substeps = match obj.get("substeps") {
        None => 10,
        Some(x) => x.as_u64().filter(|&n| n > 0).ok_or("config substeps: not a count")? as u32,
    };
    Ok(Params {
        me: text("me", "m1")?,
        other: text("other", "m2")?,
        mass_kg: num("mass_kg", 1.0)?,
        k_wall: num("k_wall_n_m", 1.0)?,
        k_couple: num("k_couple_n_m", 0.5)?,
        x0: num("x0_m", 0.0)?,
        v0: num("v0_m_s", 0.0)?,
        substeps,
    })
}

impl Mass {
    fn accel(&self, x: f64, xo: f64) -> f64 {
        let p = self.p.as_ref().unwrap();
        (-p.k_wall * x - self.k_couple * (x - xo)) / p.mass_kg
    }

    /// RK4 over `dt_s` in `substeps` steps with the other mass held at `xo`.
    fn advance(&mut self, xo: f64, dt_s: f64) {
        let n = self.p.as_ref().unwrap().substeps;
        let h = dt_s / n as f64;
        let (mut x, mut v) = (self.x, self.v);
        for _ in 0..n {
            let (k1x, k1v) = (v, self.accel(x, xo));
            let (k2x, k2v) = (v + 0.5 * h * k1v, self.accel(x + 0.5 * h * k1x, xo));
            let (k3x, k3v) = (v + 0.5 * h * k2v, self.accel(x + 0.5 * h * k2x, xo));
            let (k4x, k4v) = (v + h * k3v, self.accel(x + h * k3x, xo));
            x += h / 6.0 * (k1x + 2.0 * k2x + 2.0 * k3x + k4x);
            v += h / 6.0 * (k1v + 2.0 * k2v + 2.0 * k3v + k4v);
        }
        self.x = x;
        self.v = v;
    }
}

impl Router for Mass {
    fn ports(&mut self) -> &mut Ports {
        &mut self.ports
    }

    fn initialize(&mut self, ctx: &Context) -> Result<(), RouterError> {
        let p = params(&ctx.config_json)?;
        self.out = format!("{}.state", p.me);
        self.ports.provide::<MassState>(&self.out);
        self.ports.want::<MassState>(&format!("{}.state", p.other));
        self.x = p.x0;
        self.v = p.v0;
        self.k_couple = p.k_couple;
        self.p = Some(p);
        Ok(())
    }

    fn route_out(&mut self, _t_ns: i64) -> Result<Vec<Publication>, RouterError> {
        let s = MassState { position_m: self.x, velocity_m_s: self.v };
        Ok(vec![Publication::of(&self.out, &s)])
    }

    fn route_in(&mut self, m: &Message) -> Result<(), RouterError> {
        self.x_other = Some(m.decode::<MassState>()?.position_m);
        Ok(())
    }

    fn step(&mut self, _t_ns: i64, dt_ns: i64) -> Result<(), RouterError> {
        let xo = self.x_other.ok_or("stepping without the other mass's state")?;
        self.advance(xo, dt_ns as f64 / 1e9);
        Ok(())
    }

    fn variables(&mut self) -> Vec<Variable<'_>> {
        vec![
            Variable::float64("x", &mut self.x, true),
            Variable::float64("v", &mut self.v, true),
            Variable::float64("k_couple_n_m", &mut self.k_couple, true),
        ]
    }
}

fn main() {
    let argv: Vec<String> = std::env::args().skip(1).collect();
    std::process::exit(run_node(&mut Mass::default(), &argv));
}
