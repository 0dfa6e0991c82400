package dev.blacklion;

import blacklion.v1.ControlOuterClass.Control;
import blacklion.v1.ControlOuterClass.ErrorCode;
import blacklion.v1.ControlOuterClass.Initialize;
import blacklion.v1.ControlOuterClass.Tick;
import blacklion.v1.ControlOuterClass.Welcome;
import com.google.protobuf.Descriptors.Descriptor;
import java.io.IOException;
import java.io.PrintWriter;
import java.io.StringWriter;
import java.nio.ByteBuffer;
import java.nio.channels.Pipe;
import java.nio.charset.StandardCharsets;
import java.nio.file.Files;
import java.nio.file.Path;
import java.util.ArrayDeque;
import java.util.ArrayList;
import java.util.HashSet;
import java.util.List;
import java.util.Map;
import java.util.Set;
import java.util.TreeMap;
import java.util.concurrent.atomic.AtomicBoolean;
import org.zeromq.SocketType;
import org.zeromq.ZMQ;
import org.zeromq.ZMQException;

/**
 * Runs one node's part of a run on JeroMQ: the control DEALER, then PUB and SUB. One thread waits
 * for everything (DEALER, SUB, the DEALER's monitor, SIGTERM), as docs/protocol.md's checklist
 * asks: an Error or a Heartbeat can come in every wait. A wait for data polls the DEALER, SUB, the
 * monitor and a SIGTERM pipe; a wait on the control link alone (a batched tick's) is a blocking
 * receive on the DEALER in slices of {@link #CONTROL_SLICE_MS}.
 */
public final class Delegate {
  /** Exit codes of a node process, as the Python and C++ Delegates' (docs/protocol.md). */
  public static final int EXIT_OK = 0;

  public static final int EXIT_NODE_FAILURE = 1;
  public static final int EXIT_PROTOCOL = 2;
  public static final int EXIT_ABORTED = 3;
  public static final int EXIT_CONTROLLER_LOST = 4;
  public static final int EXIT_TERMINATED = 143;

  /**
   * ZMQ_HANDSHAKE_IVL of every socket (JeroMQ's default, 30 s, would stall a run; see {@link
   * #KICK_MS}).
   */
  public static final int HANDSHAKE_IVL_MS = 2000;

  /**
   * The first wait for the Welcome before the Delegate kicks JeroMQ's I/O thread (doubled up to 2
   * s). JeroMQ 0.6.0's connecting side sometimes (1 to 10 fresh tcp connections in a hundred in a
   * loop of DEALER connects on this machine) hands the connected channel from its connecter to its
   * engine within one pass of its I/O thread's Poller, which then leaves the channel out of the
   * selector (jeromq PR #1022): the engine has read what had arrived (with this project's
   * controller, its whole greeting, after which JeroMQ cancels the handshake timer) but never
   * writes, and waits for ever. A later change of that Poller's set of channels registers the
   * channel again: {@link #kick}.
   */
  public static final long KICK_MS = 250;

  /**
   * The longest blocking receive on the control link alone (ms): the DEALER's monitor and the
   * SIGTERM flag are looked at between two. That wait does not go through JeroMQ's Poller, whose
   * poll costs several times a blocking receive (a 64-byte DEALER round trip to a ROUTER echo
   * took 4-5 times as long with ZMQ.Poller and non-blocking receives as with blocking ones on
   * this machine; bench/delegates.py), and a batched tick is a wait on the control link alone.
   */
  public static final int CONTROL_SLICE_MS = 100;

  /** The first wait between readiness probes (doubled up to 320 ms, as in Python). */
  public static final long PROBE_INTERVAL_MS = 20;

  /** CURVE client keys (32 bytes each): the controller's public key, this node's pair. */
  public record Curve(byte[] serverKey, byte[] publicKey, byte[] secretKey) {}

  /** Options of a Delegate. */
  public static final class Options {
    /**
     * Sync, async or listener; null (the default): async for an {@link AsyncRouter}, else sync. An
     * async node needs an AsyncRouter, and an AsyncRouter runs only as an async node.
     */
    public Kind kind;

    /** Wait this long for Welcome (ms). */
    public long connectTimeoutMs = 30_000;

    /** Register.token, and the PLAIN password of PUB and SUB (unless CURVE). */
    public String token = "";

    /** Ask for batched ticks. */
    public boolean batched = true;

    /** CURVE keys, or null for none. */
    public Curve curve;
  }

  private static final class RouterFailure extends RuntimeException {
    private static final long serialVersionUID = 1L;
    final String where;

    RouterFailure(String where, Throwable cause) {
      super(cause + "\n  in Router." + where, cause);
      this.where = where;
    }
  }

  private static final class ControllerLost extends RuntimeException {
    private static final long serialVersionUID = 1L;

    ControllerLost(String message) {
      super(message);
    }
  }

  private static final class Terminated extends RuntimeException {
    private static final long serialVersionUID = 1L;

    Terminated() {
      super("terminated by SIGTERM");
    }
  }

  @FunctionalInterface
  private interface Call<T> {
    T call() throws Exception;
  }

  private final Router router;
  private final String name;
  private final String addr;
  private final Options opt;
  private final Kind kind;
  private final Core core;

  // an async node's run on a thread of its own (start, waitInitialized, join)
  private final Object life = new Object();
  private Thread thread;
  private boolean initialized;
  private boolean ended;
  private int exitCode = EXIT_NODE_FAILURE;

  private ZMQ.Context ctx;
  private ZMQ.Socket dealer;
  private ZMQ.Socket monitor;
  private ZMQ.Socket pub;
  private ZMQ.Socket sub;
  private ZMQ.Poller allPoller;
  private Pipe termPipe;
  private final AtomicBoolean terminated = new AtomicBoolean();
  private int dealerTimeoutMs = -1; // the DEALER's ZMQ_RCVTIMEO as last set
  private final ArrayDeque<byte[]> pendingControl = new ArrayDeque<>();
  private boolean linkLost;
  private boolean linkUp; // a ZMTP handshake of the DEALER has succeeded
  private long hbIntervalMs;
  private long hbTimeoutMs;
  private long idleMs = 30_000;
  private long lastHeard;
  private long lastSent;
  private long ticks;
  private Map<String, String> matched = Map.of(); // name -> type
  private boolean finishCalled;

  /** Why the run ended badly (null if it did not). */
  public String error;

  /** A Delegate for {@code router} named {@code name} at the control endpoint {@code addr}. */
  public Delegate(Router router, String name, String addr, Options opt) {
    boolean async = router instanceof AsyncRouter;
    Kind kind = opt.kind != null ? opt.kind : async ? Kind.ASYNC : Kind.SYNC;
    if (kind == Kind.ASYNC && !async) {
      throw new IllegalArgumentException(
          "an async node needs an AsyncRouter: "
              + router.getClass().getName()
              + " is a Router (subclass dev.blacklion.AsyncRouter and put the application in"
              + " main())");
    }
    if (async && kind != Kind.ASYNC) {
      throw new IllegalArgumentException(
          router.getClass().getName()
              + " is an AsyncRouter: it runs as an async node, not "
              + kind.name().toLowerCase(java.util.Locale.ROOT));
    }
    this.kind = kind;
    if (!addr.startsWith("tcp://")) {
      throw new IllegalArgumentException(
          "controller '"
              + addr
              + "': the Java Delegate speaks tcp:// only (JeroMQ's ipc:// is tcp on loopback,"
              + " not libzmq's Unix-domain ipc; unix:// needs ipc for the data plane)");
    }
    this.router = router;
    this.name = name;
    this.addr = addr;
    this.opt = opt;
    this.core = new Core(name, kind, opt.batched);
    core.language = "java (" + System.getProperty("java.version") + ")";
    core.host = hostname();
    core.pid = (int) ProcessHandle.current().pid();
    core.heartbeats = true;
    core.token = opt.curve == null ? opt.token : "";
  }

  private static String hostname() {
    try {
      return Files.readString(Path.of("/proc/sys/kernel/hostname")).strip();
    } catch (IOException | RuntimeException e) {
      String h = System.getenv("HOSTNAME");
      return h == null ? "" : h;
    }
  }

  /** The sans-I/O core (for tests and tools). */
  public Core core() {
    return core;
  }

  private void log(String level, String msg) {
    System.err.println("[" + name + "] " + level + ": " + msg);
    System.err.flush();
  }

  private static long now() {
    return System.nanoTime() / 1_000_000;
  }

  private void send(byte[] frame) {
    if (!dealer.send(frame, 0)) {
      throw new ControllerLost("controller at " + addr + ": send failed");
    }
    lastSent = now();
  }

  private <T> T call(String where, Call<T> f) {
    try {
      return f.call();
    } catch (NodeError | Terminated | ControllerLost e) {
      throw e;
    } catch (Exception e) {
      throw new RouterFailure(where, e);
    }
  }

  private void callVoid(String where, Call<Void> f) {
    call(where, f);
  }

  // --- sockets ------------------------------------------------------------------------------

  private void secure(ZMQ.Socket s, boolean plain) {
    if (opt.curve != null) {
      s.setCurveServerKey(opt.curve.serverKey());
      s.setCurvePublicKey(opt.curve.publicKey());
      s.setCurveSecretKey(opt.curve.secretKey());
    } else if (plain && !opt.token.isEmpty()) {
      s.setPlainUsername(name.getBytes(StandardCharsets.UTF_8));
      s.setPlainPassword(opt.token.getBytes(StandardCharsets.UTF_8));
    }
  }

  private void open() throws IOException {
    ctx = ZMQ.context(1);
    dealer = ctx.socket(SocketType.DEALER);
    dealer.setLinger(2000);
    dealer.setSndHWM(0);
    dealer.setRcvHWM(0);
    dealer.setHandshakeIvl(HANDSHAKE_IVL_MS);
    secure(dealer, false);
    String mon = "inproc://blacklion-monitor-" + System.identityHashCode(this);
    dealer.monitor(mon, ZMQ.EVENT_DISCONNECTED | ZMQ.EVENT_HANDSHAKE_PROTOCOL);
    monitor = ctx.socket(SocketType.PAIR);
    monitor.connect(mon);
    termPipe = Pipe.open();
    termPipe.source().configureBlocking(false);
    try {
      dealer.connect(addr);
    } catch (ZMQException | IllegalArgumentException e) {
      throw new ControllerLost("cannot connect to " + addr + ": " + e.getMessage());
    }
  }

  /**
   * Makes JeroMQ's I/O thread register its channels again (see {@link #KICK_MS}): a listener on a
   * free loopback port, bound and closed at once, changes its Poller's set. Harmless when nothing
   * is stuck.
   */
  private void kick() {
    ZMQ.Socket s = ctx.socket(SocketType.PAIR);
    s.setLinger(0);
    try {
      s.bind("tcp://127.0.0.1:*");
    } catch (ZMQException e) {
      // no port free: the next kick tries again
    } finally {
      s.close();
    }
  }

  private void connectData(String frontend, String backend) {
    pub = ctx.socket(SocketType.PUB);
    pub.setSndHWM(0); // never drop: a loss would break the lock-step
    pub.setLinger(2000);
    pub.setHandshakeIvl(HANDSHAKE_IVL_MS);
    secure(pub, true);
    sub = ctx.socket(SocketType.SUB);
    sub.setRcvHWM(kind == Kind.LISTENER ? 10000 : 0);
    sub.setHandshakeIvl(HANDSHAKE_IVL_MS);
    secure(sub, true);
    try {
      pub.connect(frontend);
      sub.connect(backend);
    } catch (ZMQException | IllegalArgumentException e) {
      throw new ControllerLost("cannot connect the data sockets: " + e.getMessage());
    }
    allPoller = ctx.poller(4);
    allPoller.register(dealer, ZMQ.Poller.POLLIN);
    allPoller.register(monitor, ZMQ.Poller.POLLIN);
    allPoller.register(termPipe.source(), ZMQ.Poller.POLLIN);
    allPoller.register(sub, ZMQ.Poller.POLLIN);
  }

  private void close(boolean flush) {
    for (ZMQ.Socket s : new ZMQ.Socket[] {sub, pub, monitor, dealer}) {
      if (s != null) {
        if (!flush) {
          s.setLinger(0);
        }
        try {
          s.close();
        } catch (RuntimeException e) {
          // closing anyway
        }
      }
    }
    if (allPoller != null) {
      allPoller.close();
    }
    if (ctx != null) {
      ctx.term();
    }
    if (termPipe != null) {
      try {
        termPipe.source().close();
        termPipe.sink().close();
      } catch (IOException e) {
        // closing anyway
      }
    }
  }

  /** Called from the SIGTERM handler's thread: wakes the polling thread. */
  void terminate() {
    if (terminated.compareAndSet(false, true) && termPipe != null) {
      try {
        termPipe.sink().write(ByteBuffer.wrap(new byte[] {1}));
      } catch (IOException e) {
        // the loop sees the flag at its next wake-up
      }
    }
  }

  // --- waiting --------------------------------------------------------------------------------

  /** One frame from the DEALER (messages of several frames are dropped), or null. */
  private byte[] recvControl() {
    while (true) {
      byte[] f = dealer.recv(ZMQ.DONTWAIT);
      if (f == null) {
        return null;
      }
      if (!dealer.hasReceiveMore()) {
        return f;
      }
      while (dealer.hasReceiveMore()) {
        dealer.recv(0);
      }
    }
  }

  /** One frame from the DEALER, waiting at most {@code timeoutMs} (> 0) for it; or null. */
  private byte[] recvControl(int timeoutMs) {
    if (timeoutMs != dealerTimeoutMs) {
      dealer.setReceiveTimeOut(timeoutMs);
      dealerTimeoutMs = timeoutMs;
    }
    byte[] f = dealer.recv(0);
    if (f == null || !dealer.hasReceiveMore()) {
      return f;
    }
    while (dealer.hasReceiveMore()) { // dropped, as recvControl() does
      dealer.recv(0);
    }
    return null;
  }

  private List<byte[]> recvData() {
    byte[] f = sub.recv(ZMQ.DONTWAIT);
    if (f == null) {
      return null;
    }
    List<byte[]> frames = new ArrayList<>(2);
    frames.add(f);
    while (sub.hasReceiveMore()) {
      frames.add(sub.recv(0));
    }
    return frames;
  }

  private void checkMonitor() {
    while (true) {
      ZMQ.Event e = ZMQ.Event.recv(monitor, ZMQ.DONTWAIT);
      if (e == null) {
        return;
      }
      if (e.getEvent() == ZMQ.EVENT_HANDSHAKE_PROTOCOL) {
        linkUp = true;
      } else if (e.getEvent() == ZMQ.EVENT_DISCONNECTED && linkUp) {
        // the link had been up: the controller closed it (a connection that never finished its
        // handshake is only JeroMQ's reconnect, HANDSHAKE_IVL_MS)
        linkLost = true;
      }
    }
  }

  /** What one wait brought: a control frame, a data message, or nothing (time out). */
  private record Event(byte[] control, List<byte[]> data) {}

  private static final Event NOTHING = new Event(null, null);

  private Event wait(long timeoutMs, boolean withData) {
    long deadline = now() + timeoutMs;
    while (true) {
      if (terminated.get()) {
        throw new Terminated();
      }
      byte[] c = pendingControl.isEmpty() ? recvControl() : pendingControl.poll();
      if (c != null) {
        return new Event(c, null);
      }
      if (withData) {
        List<byte[]> d = recvData();
        if (d != null) {
          return new Event(null, d);
        }
      }
      checkMonitor();
      if (linkLost) {
        // what arrived before the link ended (an Error) comes first: JeroMQ's I/O thread queued
        // it before it told the monitor, but it may have reached the DEALER after the look above
        c = recvControl();
        if (c != null) {
          return new Event(c, null);
        }
        throw new ControllerLost("controller at " + addr + " closed the link (controller lost)");
      }
      long left = deadline - now();
      if (left <= 0) {
        return NOTHING;
      }
      if (withData) {
        allPoller.poll(left);
      } else {
        c = recvControl((int) Math.min(left, CONTROL_SLICE_MS));
        if (c != null) {
          return new Event(c, null);
        }
      }
    }
  }

  private long slice(long left) {
    return hbIntervalMs > 0 && hbIntervalMs < left ? hbIntervalMs : left;
  }

  /** Decodes one control frame; null for a heartbeat. */
  private Control receive(byte[] b) {
    lastHeard = now();
    Control c = core.receiveControl(b);
    return c.getBodyCase() == Control.BodyCase.HEARTBEAT ? null : c;
  }

  /** Sends a heartbeat when due and gives up a controller gone silent. */
  private void keepalive() {
    if (hbIntervalMs == 0) {
      return;
    }
    long t = now();
    if (t - lastHeard > hbTimeoutMs) {
      byte[] c = recvControl(); // after a long callback: read what is queued first
      if (c != null) {
        pendingControl.add(c);
      } else {
        throw new ControllerLost(
            String.format(
                "controller at %s silent for %.3g s (no heartbeat); giving up",
                addr, (t - lastHeard) / 1000.0));
      }
    }
    if (t - lastSent >= hbIntervalMs) {
      send(core.heartbeat());
    }
  }

  /** The next control message (heartbeats absorbed), waiting at most {@code timeoutMs}. */
  private Control next(long timeoutMs) {
    long deadline = now() + timeoutMs;
    while (true) {
      long left = deadline - now();
      if (left <= 0) {
        throw new ControllerLost(
            String.format(
                "controller at %s silent for %.3g s; giving up", addr, timeoutMs / 1000.0));
      }
      Event e = wait(slice(left), false);
      if (e.control() != null) {
        Control c = receive(e.control());
        if (c != null) {
          return c;
        }
        if (hbIntervalMs > 0) { // the controller is alive (e.g. halted): wait on
          deadline = now() + timeoutMs;
        }
      }
      keepalive();
    }
  }

  /** The answer to Register, kicking JeroMQ's I/O thread while it does not come. */
  private Welcome welcome() {
    long deadline = now() + opt.connectTimeoutMs;
    long kickAt = now() + KICK_MS;
    for (long k = KICK_MS; ; k = Math.min(2 * k, 2000)) {
      Event e = wait(Math.max(0, Math.min(kickAt, deadline) - now()), false);
      Control c = e.control() == null ? null : receive(e.control());
      if (c != null) {
        return c.getWelcome(); // the core lets only a Welcome through here (an Error throws)
      }
      if (now() >= deadline) {
        throw new ControllerLost(
            String.format(
                "controller at %s silent for %.3g s; giving up",
                addr, opt.connectTimeoutMs / 1000.0));
      }
      kick();
      kickAt = now() + k;
    }
  }

  // --- the run --------------------------------------------------------------------------------

  /**
   * Takes part in one run from registration to Finish; returns the exit code. For an async node
   * that is {@link AsyncRouter#runWith}: the application's main() on this thread, the Delegate on
   * a thread of its own.
   */
  public int run() {
    if (kind == Kind.ASYNC) {
      return ((AsyncRouter) router).runWith(this);
    }
    return runHere();
  }

  /** Starts the run on a thread of its own (an async node's; see {@link #join}). */
  void start() {
    Thread t = new Thread(this::runAndEnd, "blacklion-delegate-" + name);
    synchronized (life) {
      if (thread != null) {
        throw new IllegalStateException("the Delegate has been started already");
      }
      thread = t;
    }
    t.start();
  }

  private void runAndEnd() {
    int code = EXIT_NODE_FAILURE;
    try {
      code = runHere();
    } finally {
      synchronized (life) {
        exitCode = code;
        ended = true;
        life.notifyAll();
      }
    }
  }

  /** Blocks until the router's initialize has returned (true) or the run ended first (false). */
  boolean waitInitialized() {
    synchronized (life) {
      boolean interrupted = false;
      while (!initialized && !ended) {
        try {
          life.wait();
        } catch (InterruptedException e) {
          interrupted = true;
        }
      }
      if (interrupted) {
        Thread.currentThread().interrupt();
      }
      return initialized;
    }
  }

  private void setInitialized() {
    synchronized (life) {
      initialized = true;
      life.notifyAll();
    }
  }

  /** Waits for the thread {@link #start} started to end; returns the run's exit code. */
  int join() {
    Thread t;
    synchronized (life) {
      t = thread;
    }
    boolean interrupted = false;
    while (t != null && t.isAlive()) {
      try {
        t.join();
      } catch (InterruptedException e) {
        interrupted = true;
      }
    }
    if (interrupted) {
      Thread.currentThread().interrupt();
    }
    synchronized (life) {
      return exitCode;
    }
  }

  private int runHere() {
    Object signal = Signals.install(this);
    int code;
    boolean flush = true;
    try {
      open();
      lastHeard = now();
      code = loop();
    } catch (Throwable t) {
      code = failed(t);
      flush = code == EXIT_NODE_FAILURE || code == EXIT_PROTOCOL;
    } finally {
      Signals.restore(signal);
    }
    close(flush);
    return code;
  }

  private void finishOnce(String reason) {
    if (!finishCalled) {
      finishCalled = true;
      try {
        router.finish(reason);
      } catch (RuntimeException e) {
        log("ERROR", "Router.finish failed: " + e);
      }
    }
  }

  private void trySend(byte[] frame) {
    if (dealer != null) {
      dealer.send(frame, ZMQ.DONTWAIT);
    }
  }

  private static String trace(Throwable t) {
    StringWriter w = new StringWriter();
    t.printStackTrace(new PrintWriter(w));
    return w.toString();
  }

  private int failed(Throwable t) {
    int code;
    String finish;
    if (t instanceof NodeError) {
      NodeError e = (NodeError) t;
      error = e.getMessage();
      finish = e.getMessage();
      boolean abort =
          e.code == ErrorCode.ERROR_CODE_RUN_ABORTED
              || e.code == ErrorCode.ERROR_CODE_TIMEOUT
              || e.code == ErrorCode.ERROR_CODE_CONFLICT;
      if (e.fromController && abort) {
        log("ERROR", "run aborted by the controller: " + e.getMessage());
        code = EXIT_ABORTED;
      } else if (e.fromController) {
        log("ERROR", "refused by the controller: " + e.getMessage());
        code = EXIT_PROTOCOL;
      } else {
        log("ERROR", e.getMessage());
        trySend(core.error(e.code, e.getMessage()));
        code = EXIT_PROTOCOL;
      }
    } else if (t instanceof ControllerLost) {
      error = t.getMessage();
      finish = t.getMessage();
      log("ERROR", t.getMessage());
      code = EXIT_CONTROLLER_LOST;
    } else if (t instanceof Terminated) {
      error = "terminated";
      finish = "terminated";
      log("ERROR", "terminated by SIGTERM");
      code = EXIT_TERMINATED;
    } else if (t instanceof RouterFailure) {
      Throwable cause = t.getCause();
      error = t.getMessage();
      finish = cause.toString();
      String text = trace(cause) + "  in Router." + ((RouterFailure) t).where;
      log("ERROR", "router failed:\n" + text);
      trySend(core.error(ErrorCode.ERROR_CODE_NODE_FAILURE, text));
      code = EXIT_NODE_FAILURE;
    } else {
      error = "delegate failed: " + t;
      finish = t.toString();
      log("ERROR", error + "\n" + trace(t));
      trySend(core.error(ErrorCode.ERROR_CODE_NODE_FAILURE, error + "\n" + trace(t)));
      code = EXIT_NODE_FAILURE;
    }
    finishOnce("aborted: " + finish);
    return code;
  }

  private int loop() {
    send(core.register());
    Welcome w = welcome();
    hbIntervalMs = Integer.toUnsignedLong(w.getHeartbeatIntervalMs());
    hbTimeoutMs = Integer.toUnsignedLong(w.getHeartbeatTimeoutMs());
    idleMs = Math.max(opt.connectTimeoutMs, Integer.toUnsignedLong(w.getIdleTimeoutMs()));
    String runId = w.getRunId();
    while (true) {
      Control c = next(idleMs);
      switch (c.getBodyCase()) {
        case INITIALIZE:
          Initialize in = c.getInitialize();
          if (in.getIdleTimeoutMs() > 0) {
            idleMs = Integer.toUnsignedLong(in.getIdleTimeoutMs());
          }
          connectData(in.getFrontend(), in.getBackend());
          ticks = in.getTicks();
          Context context =
              new Context(
                  name,
                  in.getConfigJson(),
                  runId,
                  in.getDtNs(),
                  in.getStartTimeNs(),
                  in.getTicks(),
                  in.getSeed(),
                  in.getFirstTick());
          callVoid(
              "initialize",
              () -> {
                router.initialize(context);
                router.afterInitialize(context);
                return null;
              });
          setInitialized();
          send(core.initializeDone());
          break;
        case DESIRED_NAMES_REQUEST:
          send(core.desiredNames(router.wants().keySet()));
          break;
        case MATCH_REQUEST:
          match(c.getMatchRequest().getNamesList());
          break;
        case READY_CHECK:
          readyCheck();
          send(core.readyDone());
          if (kind == Kind.LISTENER) {
            return listen();
          }
          break;
        case TICK:
          tick(c.getTick());
          break;
        case INSPECT:
          send(core.inspectReply(router.inspect(c.getInspect())));
          break;
        case FINISH:
          finishOnce(c.getFinish().getReason());
          send(core.finishDone());
          return EXIT_OK;
        default:
          throw NodeError.badMessage("unexpected " + Wire.controlField(c));
      }
    }
  }

  private void match(List<String> names) {
    Map<String, Descriptor> provides = router.provides();
    TreeMap<String, Descriptor> m = new TreeMap<>();
    for (String n : names) {
      Descriptor d = provides.get(n);
      if (d != null) {
        m.put(n, d);
      }
    }
    matched = Router.typeNames(m);
    byte[] fds = m.isEmpty() ? new byte[0] : Router.descriptorSet(m.values());
    send(core.matchReply(matched, fds));
  }

  private void sendFrames(List<byte[]> f) {
    for (int i = 0; i < f.size(); i++) {
      boolean ok = i + 1 < f.size() ? pub.sendMore(f.get(i)) : pub.send(f.get(i), 0);
      if (!ok) {
        throw new ControllerLost("publish failed");
      }
    }
  }

  /** Proves both data paths: our hello reaches the broker, its echo our SUB. */
  private void readyCheck() {
    List<byte[]> topics = core.subscriptions();
    Set<String> keep = new HashSet<>();
    for (byte[] t : topics) {
      keep.add(new String(t, StandardCharsets.ISO_8859_1));
    }
    for (byte[] old : core.previousSubscriptions()) { // after a rematch
      if (!keep.contains(new String(old, StandardCharsets.ISO_8859_1))) {
        sub.unsubscribe(old);
      }
    }
    for (byte[] t : topics) {
      sub.subscribe(t);
    }
    long deadline = now() + idleMs;
    for (int attempt = 0; now() < deadline; attempt++) {
      if (attempt >= 3) { // not echoed within 60 ms: a data socket may be stuck (KICK_MS)
        kick();
      }
      sendFrames(core.hello(attempt));
      long until = now() + (PROBE_INTERVAL_MS << Math.min(attempt, 4));
      for (long left = until - now(); left > 0; left = until - now()) {
        Event e = wait(left, true);
        if (e.control() != null) {
          receive(e.control()); // only a heartbeat or an Error can come now
        }
        keepalive();
        if (e.data() != null && core.receiveData(e.data()).ready()) {
          return;
        }
      }
    }
    throw new ControllerLost(
        String.format("readiness probe not echoed within %.3g s", idleMs / 1000.0));
  }

  private List<List<byte[]>> publish(long tNs, long k, boolean send) {
    List<Publication> out = call("routeOut", () -> router.routeOut(tNs));
    if (out == null) {
      out = List.of();
    }
    for (Publication p : out) {
      String t = matched.get(p.name());
      if (t != null && !t.equals(p.type())) {
        throw new RouterFailure(
            "routeOut",
            new IllegalArgumentException(
                "'" + p.name() + "' is a " + p.type() + ", matched as " + t));
      }
    }
    List<List<byte[]>> frames = core.publishTick(out, k);
    if (!send) {
      return frames;
    }
    for (List<byte[]> f : frames) {
      sendFrames(f);
    }
    return List.of();
  }

  private void tick(Tick t) {
    long t0 = System.nanoTime();
    long k = t.getTick();
    if (core.needsPublish(k)) {
      publish(t.getSimTimeNs(), k, true);
    }
    List<Message> msgs = tickData();
    for (String p : core.takeNewlyStale()) {
      List<String> names = core.stalePublishers().get(p);
      callVoid(
          "stale",
          () -> {
            router.stale(p, names);
            return null;
          });
    }
    Map<String, Descriptor> wants = router.wants();
    for (Message m : msgs) {
      Descriptor want = wants.get(m.name());
      if (want != null && !want.getFullName().equals(m.type())) {
        throw NodeError.badMessage(
            "'"
                + m.name()
                + "' arrives as '"
                + m.type()
                + "', this node expects '"
                + want.getFullName()
                + "'");
      }
      callVoid(
          "routeIn",
          () -> {
            router.routeIn(m);
            return null;
          });
    }
    callVoid(
        "step",
        () -> {
          router.step(t.getSimTimeNs(), t.getDtNs());
          return null;
        });
    List<List<byte[]>> early = List.of();
    // not async (as the C++ Delegate): the application's sends go out at the next Tick
    if (kind == Kind.SYNC && !t.getHold() && !core.publishNames().isEmpty() && k + 1 < ticks) {
      // the state after this step is what the next Tick would publish: send it now
      early = publish(t.getSimTimeNs() + t.getDtNs(), k + 1, !core.batched());
    }
    send(core.tock(System.nanoTime() - t0, early));
  }

  private List<Message> tickData() {
    long deadline = now() + idleMs;
    while (true) {
      for (List<byte[]> f = recvData(); f != null; f = recvData()) {
        core.receiveData(f);
      }
      List<Message> msgs = core.tickData();
      if (msgs != null) {
        return msgs;
      }
      long left = deadline - now();
      if (left <= 0) {
        throw new ControllerLost(
            String.format(
                "tick data from %s incomplete after %.3g s", core.upstream(), idleMs / 1000.0));
      }
      Event e = wait(slice(left), true);
      if (e.control() != null) {
        receive(e.control()); // only a heartbeat or an Error can come mid-tick
      }
      if (e.data() != null) {
        core.receiveData(e.data());
      }
      keepalive();
    }
  }

  /**
   * A listener, after the readiness check: answers each Tick at once, and between control messages
   * hands over the newest message of each name that arrived (in name order).
   */
  private int listen() {
    long last = now();
    while (true) {
      long timeout = hbIntervalMs > 0 ? hbIntervalMs : idleMs;
      Event e = wait(timeout, true);
      keepalive();
      if (e.data() != null) {
        TreeMap<String, Message> newest = new TreeMap<>();
        List<byte[]> f = e.data();
        for (int n = 0; f != null && n < 10000; n++) {
          Message m = core.receiveData(f).message();
          if (m != null) {
            newest.put(m.name(), m);
          }
          f = n + 1 < 10000 ? recvData() : null;
        }
        for (Message m : newest.values()) {
          callVoid(
              "routeIn",
              () -> {
                router.routeIn(m);
                return null;
              });
        }
        continue;
      }
      if (e.control() == null) {
        if (now() - last > idleMs) {
          throw new ControllerLost(
              String.format("controller at %s silent for %.3g s", addr, idleMs / 1000.0));
        }
        continue;
      }
      last = now();
      Control c = receive(e.control());
      if (c == null) {
        continue;
      }
      switch (c.getBodyCase()) {
        case TICK:
          Tick t = c.getTick();
          send(core.tock(0, null));
          callVoid(
              "step",
              () -> {
                router.step(t.getSimTimeNs(), t.getDtNs());
                return null;
              });
          break;
        case MATCH_REQUEST:
          match(c.getMatchRequest().getNamesList());
          break;
        case READY_CHECK:
          readyCheck();
          send(core.readyDone());
          break;
        case INSPECT:
          send(core.inspectReply(router.inspect(c.getInspect())));
          break;
        case FINISH:
          finishOnce(c.getFinish().getReason());
          send(core.finishDone());
          return EXIT_OK;
        default:
          throw NodeError.badMessage("unexpected " + Wire.controlField(c));
      }
    }
  }
}
