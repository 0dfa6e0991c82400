"""Who may reach a run: CURVE keys, or per-run node tokens; operators alone reach ``ctl``.

Two ways in, one ZAP handler (``Gatekeeper``, a thread of the controller's process):

- **CURVE** (``[security] curve = true``): the controller is a CURVE server on all its sockets
  and admits only the public keys the scenario allows, so a process without an allowed key can
  neither register (control), publish (frontend) nor subscribe (backend, listener backend).
  Keys are ZeroMQ certificate files (``name.key`` public, ``name.key_secret`` secret), made by
  ``blacklion keys``.
- **Tokens** (always, without CURVE): every node of the scenario has a secret for the run
  (``new_token``; the runner hands it to the nodes it starts in ``BLACKLION_NODE_TOKEN``, and
  writes one file per external node under ``RUN_DIR/tokens/``). A ``Register`` is admitted only
  with the node's own token, and the token is the node's ZeroMQ PLAIN password (user name: the
  node's name) on its PUB and SUB, so nobody else can publish or subscribe either. PLAIN
  travels in clear: it keeps out other users of the machine and a buggy foreign node, not a
  host that can read the network (use CURVE there; docs/security.md has the threat model).

The ZAP handler gives every admitted connection a User-Id — the node name (a token's user, or
the node a CURVE key is bound to), ``key:<Z85>`` for a CURVE key bound to no node, or
``operator:<name>`` on the ctl socket — and the controller reads it from every frame.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import secrets
import threading
from pathlib import Path

import zmq
import zmq.auth
from zmq.auth.thread import ThreadAuthenticator

from blacklion.protocol.wire import tokens_equal

log = logging.getLogger("blacklion.security")
ZAP_DOMAIN = b"blacklion"  # the nodes' sockets: control (libzmq), frontend, backend, listeners
CTL_DOMAIN = b"blacklion-ctl"  # the live control socket: operators only
OPERATOR = "operator"  # the PLAIN user of RUN_DIR/ctl.token
TOKEN_ENV = "BLACKLION_NODE_TOKEN"  # a node's token itself
TOKEN_FILE_ENV = "BLACKLION_NODE_TOKEN_FILE"  # or the file that holds it


class KeyError_(ValueError):
    """A key file or key string that cannot be used."""


def create_keys(directory: Path, name: str) -> tuple[Path, Path]:
    """Write ``name.key`` and ``name.key_secret`` into ``directory``; returns both paths."""
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    public, secret = zmq.auth.create_certificates(directory, name)
    Path(secret).chmod(0o600)
    return Path(public), Path(secret)


def public_key(spec: str | Path, base: Path | None = None) -> bytes:
    """A Z85 public key from a 40-character Z85 string or a certificate file."""
    s = str(spec)
    if len(s) == 40 and not Path(s).exists():
        try:
            zmq.utils.z85.decode(s)
        except Exception:  # noqa: BLE001
            raise KeyError_(f"{s!r} is neither a Z85 key nor a key file") from None
        return s.encode()
    p = Path(s) if base is None or Path(s).is_absolute() else base / s
    try:
        pub, _ = zmq.auth.load_certificate(p)
    except (OSError, ValueError) as exc:
        raise KeyError_(f"{p}: cannot read a public key ({exc})") from None
    return pub


def key_pair(path: str | Path, base: Path | None = None) -> tuple[bytes, bytes]:
    """(public, secret) Z85 keys from a ``.key_secret`` certificate file."""
    p = Path(path) if base is None or Path(path).is_absolute() else base / path
    try:
        pub, sec = zmq.auth.load_certificate(p)
    except (OSError, ValueError) as exc:
        raise KeyError_(f"{p}: cannot read a key pair ({exc})") from None
    if not sec:
        raise KeyError_(f"{p}: has no secret key (use the .key_secret file)")
    return pub, sec


@dataclasses.dataclass
class ServerCurve:
    """The controller's side: its key pair and the client keys it admits."""

    public: bytes
    secret: bytes
    allowed: set[bytes]
    names: dict[bytes, str] = dataclasses.field(default_factory=dict)  # key -> the node it is for

    def apply(self, sock: zmq.Socket) -> None:
        sock.curve_server = True
        sock.curve_publickey = self.public
        sock.curve_secretkey = self.secret
        sock.zap_domain = ZAP_DOMAIN


@dataclasses.dataclass
class ClientCurve:
    """A node's side: the controller's public key and the node's key pair."""

    server_public: bytes
    public: bytes
    secret: bytes

    def apply(self, sock: zmq.Socket) -> None:
        sock.curve_serverkey = self.server_public
        sock.curve_publickey = self.public
        sock.curve_secretkey = self.secret


def new_token() -> str:
    """A fresh secret: 256 random bits as 64 hex characters (a PLAIN password fits 255)."""
    return secrets.token_hex(32)


def write_secret(path: Path, text: str) -> Path:
    """Write ``text`` to ``path``, readable by this user only (mode 0600 from the start)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        os.fchmod(f.fileno(), 0o600)
        f.write(text + "\n")
    return path


def read_token(path: str | Path) -> str:
    """The token in a file (``blacklion token``, or ``RUN_DIR/tokens/NAME.token``)."""
    try:
        text = Path(path).read_text(encoding="ascii").strip()
    except (OSError, UnicodeDecodeError) as exc:
        raise KeyError_(f"{path}: cannot read a token ({exc})") from None
    if not text or len(text) > 255 or any(c.isspace() for c in text):
        raise KeyError_(f"{path}: not a token (one word of 1..255 characters)")
    return text


def token_from_env(token: str | None = None, token_file: str | None = None) -> str | None:
    """A node's token: given, else ``BLACKLION_NODE_TOKEN``, else the file named by the
    argument or ``BLACKLION_NODE_TOKEN_FILE``; None if there is none."""
    if token:
        return token
    if os.environ.get(TOKEN_ENV):
        return os.environ[TOKEN_ENV]
    path = token_file or os.environ.get(TOKEN_FILE_ENV)
    return read_token(path) if path else None


@dataclasses.dataclass
class ServerAuth:
    """What the controller's ZAP handler admits: CURVE keys (``curve``), or without CURVE each
    node's token as its PLAIN password; on the ctl socket only operators (``ctl_token`` as
    user ``operator``, or under CURVE the ``operators`` keys)."""

    curve: ServerCurve | None = None
    tokens: dict[str, str] = dataclasses.field(default_factory=dict)  # node -> token
    ctl_token: str = ""
    operators: dict[bytes, str] = dataclasses.field(default_factory=dict)  # CURVE key -> name

    def apply(self, sock: zmq.Socket, domain: bytes = ZAP_DOMAIN) -> None:
        """Make ``sock`` (a controller socket, before bind) ask the ZAP handler first."""
        if self.curve is not None:
            self.curve.apply(sock)
        else:
            sock.plain_server = True
        sock.zap_domain = domain


@dataclasses.dataclass
class ClientPlain:
    """A node's side without CURVE: its name and token as PLAIN credentials."""

    username: str
    password: str

    def apply(self, sock: zmq.Socket) -> None:
        sock.plain_username = self.username.encode()
        sock.plain_password = self.password.encode()


class _AllowList:
    def __init__(self, allowed: set[bytes]):
        self.allowed = set(allowed)
        self.denied = 0
        self.denied_keys: set[bytes] = set()
        self._lock = threading.Lock()

    def callback(self, domain, key) -> bool:
        ok = key in self.allowed
        if not ok:
            with self._lock:
                self.denied += 1
                self.denied_keys.add(key)
        return ok


class _Authenticator(ThreadAuthenticator):
    """Gives every admitted connection a User-Id: the node name its key is bound to,
    ``key:<Z85>`` for a key bound to no name, ``operator:<name>`` for an operator key, or the
    PLAIN user. Counts PLAIN refusals (by user name) beside the CURVE allow-lists' and
    compares passwords in constant time."""

    names: dict[bytes, str] = {}
    operators: dict[bytes, str] = {}
    plain_denied: dict[str, int]  # set by the Gatekeeper: PLAIN refusals by user name
    plain_lock: threading.Lock

    def curve_user_id(self, client_public_key: bytes) -> str:
        z = zmq.utils.z85.encode(client_public_key)
        if z in self.names:
            return self.names[z]
        if z in self.operators:
            return f"operator:{self.operators[z]}"
        return f"key:{z.decode()}"

    def _authenticate_plain(self, domain: str, username: str, password: str):
        expected = self.passwords.get(domain, {}).get(username)
        if expected is not None and tokens_equal(password, expected):
            return True, b"OK"
        with self.plain_lock:
            self.plain_denied[username] = self.plain_denied.get(username, 0) + 1
        return False, b"Invalid credentials"


#: the ZAP handler of each zmq context of this process (Gatekeeper says why there is one)
_ZAP: dict[int, _Authenticator] = {}


def _zap_handler(ctx: zmq.Context) -> _Authenticator:
    """The context's running ZAP handler, started on first use."""
    a = _ZAP.get(id(ctx))
    if a is None or a.context is not ctx or not a.is_alive():
        a = _ZAP[id(ctx)] = _Authenticator(ctx, log=logging.getLogger("blacklion.zap"))
        a.start()
    return a


class Gatekeeper:
    """The ZAP handler of one controller (a thread of the controller's process).

    One handler thread per zmq context serves every run of the process, each run configuring
    it anew and clearing it at its end: a ZAP socket closed at one run's end leaves
    ``inproc://zeromq.zap.01`` bound until libzmq's reaper gets to it, so a new handler for
    the next run in the same context (runs in a loop: a sweep from the Python API) failed now
    and then to bind it (EADDRINUSE)."""

    def __init__(self, ctx: zmq.Context, auth: ServerAuth):
        curve = auth.curve
        self.nodes = _AllowList(curve.allowed if curve else set())
        self.ops = _AllowList(set(auth.operators))
        self.auth = _zap_handler(ctx)
        self._clear()
        self.auth.names = dict(curve.names) if curve else {}
        self.auth.operators = dict(auth.operators)
        self.auth.plain_denied, self.auth.plain_lock = {}, threading.Lock()
        if curve is not None:
            self.auth.configure_curve_callback(
                domain=ZAP_DOMAIN.decode(), credentials_provider=self.nodes
            )
            self.auth.configure_curve_callback(
                domain=CTL_DOMAIN.decode(), credentials_provider=self.ops
            )
        else:
            self.auth.configure_plain(ZAP_DOMAIN.decode(), dict(auth.tokens))
            self.auth.configure_plain(CTL_DOMAIN.decode(), {OPERATOR: auth.ctl_token})

    def _clear(self) -> None:
        """Admit nobody: no keys, no tokens (between runs)."""
        self.auth.passwords.clear()
        self.auth.credentials_providers.clear()
        self.auth.certs.clear()

    def admit(self, key: bytes) -> None:
        """Allow one more client key on the nodes' sockets."""
        self.nodes.allowed.add(key)

    def admit_operator(self, key: bytes, name: str) -> None:
        """Allow one more operator key on the ctl socket (the run's own ``ctl`` pair)."""
        self.ops.allowed.add(key)
        self.auth.operators[key] = name

    @property
    def denied(self) -> int:
        """Connections refused: unknown CURVE keys, wrong or missing PLAIN credentials."""
        with self.auth.plain_lock:
            plain = sum(self.auth.plain_denied.values())
        return self.nodes.denied + self.ops.denied + plain

    def denied_users(self) -> dict[str, int]:
        """PLAIN refusals by the user name given (a node whose data sockets have no token)."""
        with self.auth.plain_lock:
            return dict(self.auth.plain_denied)

    def stop(self) -> None:
        """The run's end: its keys and tokens are forgotten (the thread serves the next run)."""
        self._clear()


SERVER_KEY_ENV = "BLACKLION_CURVE_SERVER_KEY"  # the controller's public key (Z85 or file)
NODE_KEY_ENV = "BLACKLION_CURVE_KEY"  # the node's .key_secret file


def client_curve(server_key: str | None = None, key: str | None = None) -> ClientCurve | None:
    """A node's CURVE settings from arguments or the environment; None if neither is given."""
    import os

    server_key = server_key or os.environ.get(SERVER_KEY_ENV)
    key = key or os.environ.get(NODE_KEY_ENV)
    if not server_key and not key:
        return None
    if not server_key or not key:
        raise KeyError_("CURVE needs both the controller's public key and this node's key pair")
    if len(key) == 81 and key[40] == ",":  # "public,secret" in Z85 (which has no comma)
        pub, sec = key[:40].encode(), key[41:].encode()
    else:
        pub, sec = key_pair(key)
    return ClientCurve(public_key(server_key), pub, sec)


def server_curve(
    scenario, run_dir: Path, local_nodes: list[str]
) -> tuple[ServerCurve, dict[str, Path]]:
    """The controller's CURVE settings for a run, and a fresh key pair for each local node
    (written under RUN_DIR/keys/; their public keys are admitted for this run only)."""
    sec, base = scenario.security, scenario.base_dir
    keydir = Path(run_dir) / "keys"
    if sec.server_key:
        pub, secret = key_pair(sec.server_key, base)
    else:
        pub_path, sec_path = create_keys(keydir, "controller")
        pub, secret = key_pair(sec_path)
    allowed = {public_key(k, base) for k in sec.allowed}
    names = {public_key(k, base): n for n, k in sec.bound.items()}
    allowed |= set(names)
    node_keys = {}
    for name in local_nodes:
        _, sec_path = create_keys(keydir, name)
        node_keys[name] = sec_path
        key = key_pair(sec_path)[0]
        allowed.add(key)
        names[key] = name
    (keydir).mkdir(parents=True, exist_ok=True)
    (keydir / "controller.key").write_text(
        f'# the controller\'s public key for this run\nmetadata\ncurve\n    public-key = "{pub.decode()}"\n'
    )
    return ServerCurve(pub, secret, allowed, names), node_keys


CTL_TOKEN_FILE = "ctl.token"  # RUN_DIR/ctl.token: the operator's PLAIN password (mode 0600)
TOKENS_DIR = "tokens"  # RUN_DIR/tokens/NAME.token: each external node's token (mode 0600)


@dataclasses.dataclass
class RunCredentials:
    """Everything secret about one run: what the controller admits (``auth``), the CURVE key
    files of the nodes the runner starts (``node_keys``), each node's token (``tokens``,
    without CURVE) and where an external node's token was written (``token_files``)."""

    auth: ServerAuth
    node_keys: dict[str, Path] = dataclasses.field(default_factory=dict)
    token_files: dict[str, Path] = dataclasses.field(default_factory=dict)

    @property
    def curve(self) -> ServerCurve | None:
        return self.auth.curve

    def node_env(self, name: str) -> dict[str, str]:
        """What a node the runner starts finds in its environment."""
        curve = self.auth.curve
        if curve is not None:
            return {SERVER_KEY_ENV: curve.public.decode(), NODE_KEY_ENV: str(self.node_keys[name])}
        return {TOKEN_ENV: self.auth.tokens[name]}


def run_credentials(scenario, run_dir: Path, local_nodes: list[str]) -> RunCredentials:
    """Make the run's secrets: CURVE keys (``[security] curve``) or a token per node; the ctl
    channel's credential either way (``RUN_DIR/ctl.token``, or ``keys/ctl.key_secret``).
    External nodes' tokens go to ``RUN_DIR/tokens/NAME.token`` unless the scenario fixes one
    (``[[nodes]] token_file``); the nodes the runner starts get theirs in the environment."""
    run_dir, sec = Path(run_dir), scenario.security
    operators = {public_key(k, scenario.base_dir): n for n, k in sec.operators.items()}
    if sec.curve:
        curve, node_keys = server_curve(scenario, run_dir, local_nodes)
        auth = ServerAuth(curve=curve, operators=operators)
        _, ctl_secret = create_keys(run_dir / "keys", "ctl")  # for blacklion ctl RUN_DIR
        auth.operators[key_pair(ctl_secret)[0]] = "run"
        return RunCredentials(auth, node_keys=node_keys)
    creds = RunCredentials(ServerAuth(ctl_token=new_token(), operators=operators))
    write_secret(run_dir / CTL_TOKEN_FILE, creds.auth.ctl_token)
    local = set(local_nodes)
    for n in scenario.nodes:
        if n.token_file:
            creds.auth.tokens[n.name] = read_token(Path(scenario.base_dir) / n.token_file)
            continue
        creds.auth.tokens[n.name] = token = new_token()
        if n.name not in local:
            creds.token_files[n.name] = write_secret(
                run_dir / TOKENS_DIR / f"{n.name}.token", token
            )
    if creds.token_files:
        os.chmod(run_dir / TOKENS_DIR, 0o700)
    return creds
