//! A node's command line and environment, as the Python, C++ and Go Delegates read them.
use std::time::Duration;

use crate::async_node::{self, AsyncRouter};
use crate::core::Kind;
use crate::delegate::{Curve, Delegate, Options, EXIT_NODE_FAILURE};
use crate::router::Router;

/// A node's command line: `--controller ADDR --name NAME [--kind K] [--timeout S]
/// [--token-file F]` (or `--flag=value`); BLACKLION_CONTROLLER and BLACKLION_NODE_NAME
/// otherwise.
#[derive(Clone, Debug, PartialEq)]
pub struct Args {
    pub name: String,
    pub controller: String,
    pub token_file: String,
    /// `--kind`; None: the Router's own (sync for a [`Router`], async for an [`AsyncRouter`]).
    pub kind: Option<Kind>,
    pub timeout: Duration,
}

/// Reads the command line (without the program name); other arguments are refused.
pub fn parse_args<S: AsRef<str>>(argv: &[S]) -> Result<Args, String> {
    let mut a = Args {
        name: String::new(),
        controller: String::new(),
        token_file: String::new(),
        kind: None,
        timeout: Duration::from_secs(30),
    };
    let mut i = 0;
    while i < argv.len() {
        let arg = argv[i].as_ref();
        let (key, val) = match arg.split_once('=') {
            Some((k, v)) => (k.to_string(), v.to_string()),
            None => {
                i += 1;
                let v = argv.get(i).ok_or_else(|| format!("{arg} needs a value"))?;
                (arg.to_string(), v.as_ref().to_string())
            }
        };
        match key.as_str() {
            "--controller" => a.controller = val,
            "--name" => a.name = val,
            "--token-file" => a.token_file = val,
            "--kind" => a.kind = Some(val.parse()?),
            "--timeout" => {
                let s: f64 = val.parse().map_err(|_| format!("--timeout {val}: not seconds"))?;
                if !(s > 0.0 && s.is_finite()) {
                    return Err(format!("--timeout {val}: not seconds"));
                }
                a.timeout = Duration::from_secs_f64(s);
            }
            _ => return Err(format!("unknown argument {key}")),
        }
        i += 1;
    }
    let env = |k: &str| std::env::var(k).unwrap_or_default();
    if a.controller.is_empty() {
        a.controller = env("BLACKLION_CONTROLLER");
    }
    if a.name.is_empty() {
        a.name = env("BLACKLION_NODE_NAME");
    }
    if a.name.is_empty() || a.controller.is_empty() {
        return Err(
            "give --name and --controller (or BLACKLION_NODE_NAME, BLACKLION_CONTROLLER)".into()
        );
    }
    Ok(a)
}

/// The node's token: BLACKLION_NODE_TOKEN, else the file `token_file` names, else the file
/// BLACKLION_NODE_TOKEN_FILE names; "" if none is set.
pub fn token_from_env(token_file: &str) -> Result<String, String> {
    if let Ok(t) = std::env::var("BLACKLION_NODE_TOKEN") {
        if !t.is_empty() {
            return Ok(t);
        }
    }
    let path = if token_file.is_empty() {
        std::env::var("BLACKLION_NODE_TOKEN_FILE").unwrap_or_default()
    } else {
        token_file.to_string()
    };
    if path.is_empty() {
        return Ok(String::new());
    }
    let text =
        std::fs::read_to_string(&path).map_err(|e| format!("{path}: cannot read a token ({e})"))?;
    let t = text.trim();
    if t.is_empty() || t.len() > 255 || t.chars().any(char::is_whitespace) {
        return Err(format!("{path}: not a token (one word of 1..255 characters)"));
    }
    Ok(t.to_string())
}

/// A key from a ZeroMQ certificate file (`name = "Z85"` lines).
fn certificate_key(path: &str, which: &str) -> Result<String, String> {
    let text =
        std::fs::read_to_string(path).map_err(|e| format!("{path}: cannot read a key ({e})"))?;
    for line in text.lines() {
        if let Some((k, v)) = line.split_once('=') {
            if k.trim() == which {
                return Ok(v.trim().trim_matches('"').to_string());
            }
        }
    }
    Err(format!("{path}: has no {which}"))
}

/// CURVE from BLACKLION_CURVE_SERVER_KEY (Z85, or a .key file) and BLACKLION_CURVE_KEY (a
/// .key_secret file, or "PUBLIC,SECRET" in Z85); None if neither is set.
pub(crate) fn curve_from_env() -> Result<Option<Curve>, String> {
    let server = std::env::var("BLACKLION_CURVE_SERVER_KEY").unwrap_or_default();
    let key = std::env::var("BLACKLION_CURVE_KEY").unwrap_or_default();
    if server.is_empty() && key.is_empty() {
        return Ok(None);
    }
    if server.is_empty() || key.is_empty() {
        return Err("CURVE needs both the controller's public key and this node's key pair".into());
    }
    let server_public = if server.len() == 40 && !std::path::Path::new(&server).exists() {
        server
    } else {
        certificate_key(&server, "public-key")?
    };
    let (public, secret) = if key.len() == 81 && key.as_bytes()[40] == b',' {
        (key[..40].to_string(), key[41..].to_string())
    } else {
        (certificate_key(&key, "public-key")?, certificate_key(&key, "secret-key")?)
    };
    if !zmq::has("curve").unwrap_or(false) {
        return Err("CURVE: this libzmq was built without it".into());
    }
    Ok(Some(Curve { server_public, public, secret }))
}

/// The command line and the environment as a Delegate's options; `async_router`: the node's
/// code is an [`AsyncRouter`] (kind async, and only that), else a [`Router`] (sync or listener).
fn setup<S: AsRef<str>>(argv: &[S], async_router: bool) -> Result<(Args, Options), String> {
    let a = parse_args(argv)?;
    let kind = match (a.kind, async_router) {
        (None, false) => Kind::Sync,
        (None, true) | (Some(Kind::Async), true) => Kind::Async,
        (Some(Kind::Async), false) => {
            return Err("kind async needs an AsyncRouter: run it with run_async_node".into())
        }
        (Some(k), true) => return Err(format!("an AsyncRouter runs as kind async, not {k:?}")),
        (Some(k), false) => k,
    };
    let opt = Options {
        kind,
        connect_timeout: a.timeout,
        token: token_from_env(&a.token_file)?,
        batched: std::env::var("BLACKLION_BATCHED").map_or(true, |v| v != "0"),
        curve: curve_from_env()?,
        zmtp: std::env::var("BLACKLION_ZMTP").map_or(true, |v| v != "0"),
    };
    Ok((a, opt))
}

fn run_delegate(router: &mut dyn Router, a: &Args, opt: Options) -> i32 {
    match Delegate::new(router, &a.name, &a.controller, opt) {
        Ok(mut d) => d.run(),
        Err(e) => {
            eprintln!("run_node: {e}");
            EXIT_NODE_FAILURE
        }
    }
}

/// Runs `router` as a node (sync, or a listener with `--kind listener`) to the end of the run;
/// returns the exit code for `std::process::exit`. `argv` is the command line without the
/// program name.
pub fn run_node<S: AsRef<str>>(router: &mut dyn Router, argv: &[S]) -> i32 {
    match setup(argv, false) {
        Ok((a, opt)) => run_delegate(router, &a, opt),
        Err(e) => {
            eprintln!("run_node: {e}");
            EXIT_NODE_FAILURE
        }
    }
}

/// Runs `router` as an async node (docs/writing-a-node.md, "Async nodes"): the Delegate on a
/// thread of its own, the application (`router.main`) on this one once `initialize` has
/// returned; returns the Delegate's exit code (1 if the application failed) once both are done.
pub fn run_async_node<S: AsRef<str>>(router: &mut dyn AsyncRouter, argv: &[S]) -> i32 {
    match setup(argv, true) {
        Ok((a, opt)) => {
            let name = a.name.clone();
            async_node::run_with(router, &name, move |r| run_delegate(r, &a, opt))
        }
        Err(e) => {
            eprintln!("run_async_node: {e}");
            EXIT_NODE_FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_command_line_is_the_other_delegates() {
        let a = parse_args(&[
            "--controller",
            "tcp://127.0.0.1:5",
            "--name=m1",
            "--kind",
            "listener",
            "--timeout=2.5",
            "--token-file",
            "/t",
        ])
        .unwrap();
        assert_eq!(a.controller, "tcp://127.0.0.1:5");
        assert_eq!(
            (a.name.as_str(), a.kind, a.token_file.as_str()),
            ("m1", Some(Kind::Listener), "/t")
        );
        assert_eq!(a.timeout, Duration::from_millis(2500));
        let e = parse_args(&["--name", "m1", "--controller", "x", "--bogus", "1"]).unwrap_err();
        assert_eq!(e, "unknown argument --bogus");
        assert_eq!(parse_args(&["--name"]).unwrap_err(), "--name needs a value");
        assert!(parse_args(&["--name", "a", "--controller", "b", "--kind", "fast"]).is_err());
        assert!(parse_args(&["--name", "a", "--controller", "b", "--timeout", "-1"]).is_err());
    }

    #[test]
    fn the_kind_is_the_routers_unless_given_and_must_fit_it() {
        let base = ["--name", "g", "--controller", "tcp://127.0.0.1:1"];
        let with = |k: &'static str| [&base[..], &["--kind", k]].concat();
        assert_eq!(setup(&base, false).unwrap().1.kind, Kind::Sync);
        assert_eq!(setup(&base, true).unwrap().1.kind, Kind::Async);
        assert_eq!(setup(&with("async"), true).unwrap().1.kind, Kind::Async);
        assert_eq!(setup(&with("listener"), false).unwrap().1.kind, Kind::Listener);
        let e = setup(&with("async"), false).unwrap_err();
        assert_eq!(e, "kind async needs an AsyncRouter: run it with run_async_node");
        let e = setup(&with("sync"), true).unwrap_err();
        assert_eq!(e, "an AsyncRouter runs as kind async, not Sync");
    }

    #[test]
    fn keys_are_read_from_certificate_files() {
        let p = std::env::temp_dir().join(format!("bl-rust-{}.key_secret", std::process::id()));
        std::fs::write(
            &p,
            "#   ZeroMQ CURVE **Secret** Certificate\nmetadata\ncurve\n    public-key = \"PUB\"\n    secret-key = \"SEC\"\n",
        )
        .unwrap();
        let path = p.to_str().unwrap();
        assert_eq!(certificate_key(path, "public-key").unwrap(), "PUB");
        assert_eq!(certificate_key(path, "secret-key").unwrap(), "SEC");
        assert!(certificate_key(path, "other").is_err());
        std::fs::remove_file(&p).unwrap();
    }
}
