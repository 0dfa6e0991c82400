package dev.blacklion;

import static org.junit.jupiter.api.Assertions.assertEquals;
import static org.junit.jupiter.api.Assertions.assertNotNull;
import static org.junit.jupiter.api.Assertions.assertTrue;

import blacklion.v1.ControlOuterClass.Control;
import blacklion.v1.ControlOuterClass.ErrorCode;
import blacklion.v1.ControlOuterClass.Initialize;
import blacklion.v1.ControlOuterClass.Welcome;
import java.util.concurrent.CompletableFuture;
import java.util.concurrent.TimeUnit;
import org.junit.jupiter.api.AfterEach;
import org.junit.jupiter.api.BeforeEach;
import org.junit.jupiter.api.Test;
import org.zeromq.SocketType;
import org.zeromq.ZMQ;

/** The Delegate against a hand-driven controller (a JeroMQ ROUTER): exit codes and Errors. */
class DelegateTest {
  private ZMQ.Context ctx;
  private ZMQ.Socket router;
  private String addr;

  @BeforeEach
  void bind() {
    ctx = ZMQ.context(1);
    router = ctx.socket(SocketType.ROUTER);
    router.setLinger(0);
    router.setReceiveTimeOut(20_000);
    int port = router.bindToRandomPort("tcp://127.0.0.1");
    addr = "tcp://127.0.0.1:" + port;
  }

  @AfterEach
  void close() {
    if (router != null) {
      router.close();
    }
    ctx.term();
  }

  private CompletableFuture<Integer> start(Router r) {
    Delegate.Options o = new Delegate.Options();
    o.connectTimeoutMs = 20_000;
    o.token = "secret";
    Delegate d = new Delegate(r, "n1", addr, o);
    return CompletableFuture.supplyAsync(d::run);
  }

  /** The next control message from the node: [identity, frame]. */
  private byte[][] recv() throws Exception {
    byte[] id = router.recv(0);
    assertNotNull(id, "the node sent nothing");
    assertTrue(router.hasReceiveMore());
    byte[] frame = router.recv(0);
    assertTrue(!router.hasReceiveMore(), "one frame per message");
    return new byte[][] {id, frame};
  }

  private Control recvControl(byte[][] idOut) throws Exception {
    byte[][] m = recv();
    idOut[0] = m[0];
    return Control.parseFrom(m[1]);
  }

  private void send(byte[] id, Control.Builder c) {
    router.sendMore(id);
    router.send(c.build().toByteArray(), 0);
  }

  private static Control.Builder welcome(int version, int hbMs, int hbTimeoutMs) {
    return Control.newBuilder()
        .setWelcome(
            Welcome.newBuilder()
                .setProtocolVersion(version)
                .setRunId("ab")
                .setIdleTimeoutMs(20_000)
                .setHeartbeatIntervalMs(hbMs)
                .setHeartbeatTimeoutMs(hbTimeoutMs));
  }

  private static Control.Builder error(ErrorCode code, String msg) {
    return Control.newBuilder()
        .setError(
            blacklion.v1.ControlOuterClass.Error.newBuilder()
                .setCode(code)
                .setMessage(msg)
                .setProtocolVersion(1));
  }

  static final class Quiet extends Router {}

  @Test
  void registersWithItsTokenAndARefusalExits2() throws Exception {
    CompletableFuture<Integer> run = start(new Quiet());
    byte[][] id = new byte[1][];
    Control reg = recvControl(id);
    assertEquals("n1", reg.getRegister().getName());
    assertEquals("secret", reg.getRegister().getToken());
    assertTrue(reg.getRegister().getHeartbeats());
    assertTrue(reg.getRegister().getBatched());
    assertTrue(reg.getRegister().getLanguage().startsWith("java ("));
    assertEquals(1, reg.getRegister().getProtocolVersion());
    send(id[0], error(ErrorCode.ERROR_CODE_UNKNOWN_NODE, "'n1' is not in the scenario"));
    assertEquals(Delegate.EXIT_PROTOCOL, run.get(30, TimeUnit.SECONDS));
  }

  @Test
  void anAbortExits3() throws Exception {
    CompletableFuture<Integer> run = start(new Quiet());
    byte[][] id = new byte[1][];
    recvControl(id);
    send(id[0], welcome(1, 0, 0));
    send(id[0], error(ErrorCode.ERROR_CODE_TIMEOUT, "tock timeout"));
    assertEquals(Delegate.EXIT_ABORTED, run.get(30, TimeUnit.SECONDS));
  }

  @Test
  void aWelcomeOfAnotherVersionIsAnsweredWithAnError() throws Exception {
    CompletableFuture<Integer> run = start(new Quiet());
    byte[][] id = new byte[1][];
    recvControl(id);
    send(id[0], welcome(2, 0, 0));
    Control err = recvControl(id);
    assertEquals(ErrorCode.ERROR_CODE_VERSION_MISMATCH, err.getError().getCode());
    assertEquals(Delegate.EXIT_PROTOCOL, run.get(30, TimeUnit.SECONDS));
  }

  @Test
  void aSilentControllerIsGivenUpAfterHeartbeatingExit4() throws Exception {
    CompletableFuture<Integer> run = start(new Quiet());
    byte[][] id = new byte[1][];
    recvControl(id);
    send(id[0], welcome(1, 50, 400));
    Control hb = recvControl(id);
    assertEquals(Control.BodyCase.HEARTBEAT, hb.getBodyCase());
    assertEquals(Delegate.EXIT_CONTROLLER_LOST, run.get(30, TimeUnit.SECONDS));
  }

  @Test
  void aClosedLinkIsTheControllerLostExit4() throws Exception {
    CompletableFuture<Integer> run = start(new Quiet());
    byte[][] id = new byte[1][];
    recvControl(id);
    send(id[0], welcome(1, 0, 0)); // no heartbeats: only the link's end can tell
    router.close();
    router = null;
    assertEquals(Delegate.EXIT_CONTROLLER_LOST, run.get(30, TimeUnit.SECONDS));
  }

  static final class Ground extends AsyncRouter {
    volatile boolean ran;

    @Override
    public void main() {
      ran = true;
    }
  }

  @Test
  void anAsyncRouterRegistersAsyncAndARefusalEndsItBeforeMain() throws Exception {
    Ground g = new Ground();
    CompletableFuture<Integer> run = start(g); // Delegate.run: runWith, the Delegate on a thread
    byte[][] id = new byte[1][];
    Control reg = recvControl(id);
    assertEquals(Kind.ASYNC.wire, reg.getRegister().getKind());
    send(id[0], error(ErrorCode.ERROR_CODE_KIND_MISMATCH, "'n1' is a sync node"));
    assertEquals(Delegate.EXIT_PROTOCOL, run.get(30, TimeUnit.SECONDS));
    assertTrue(!g.ran, "main() ran without initialize");
    assertTrue(g.finished().orElse("").startsWith("aborted: "), g.finished().toString());
  }

  static final class Failing extends Router {
    String finished;

    @Override
    public void initialize(Context c) {
      throw new IllegalArgumentException("no such config key 'bogus' in " + c.configJson());
    }

    @Override
    public void finish(String reason) {
      finished = reason;
    }
  }

  @Test
  void aFailingRouterSendsNodeFailureAndExits1() throws Exception {
    ZMQ.Socket front = ctx.socket(SocketType.SUB);
    ZMQ.Socket back = ctx.socket(SocketType.PUB);
    front.setLinger(0);
    back.setLinger(0);
    int fp = front.bindToRandomPort("tcp://127.0.0.1");
    int bp = back.bindToRandomPort("tcp://127.0.0.1");
    Failing r = new Failing();
    CompletableFuture<Integer> run = start(r);
    byte[][] id = new byte[1][];
    recvControl(id);
    send(id[0], welcome(1, 0, 0));
    send(
        id[0],
        Control.newBuilder()
            .setInitialize(
                Initialize.newBuilder()
                    .setFrontend("tcp://127.0.0.1:" + fp)
                    .setBackend("tcp://127.0.0.1:" + bp)
                    .setDtNs(10)
                    .setTicks(3)
                    .setConfigJson("{\"bogus\": 1}")));
    Control err = recvControl(id);
    assertEquals(ErrorCode.ERROR_CODE_NODE_FAILURE, err.getError().getCode());
    assertTrue(err.getError().getMessage().contains("no such config key 'bogus'"), err.toString());
    assertTrue(err.getError().getMessage().contains("in Router.initialize"), err.toString());
    assertEquals(Delegate.EXIT_NODE_FAILURE, run.get(30, TimeUnit.SECONDS));
    assertTrue(r.finished.startsWith("aborted: "), r.finished);
    front.close();
    back.close();
  }
}
