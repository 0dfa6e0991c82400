package dev.blacklion;

import static org.junit.jupiter.api.Assertions.assertEquals;
import static org.junit.jupiter.api.Assertions.assertFalse;
import static org.junit.jupiter.api.Assertions.assertThrows;
import static org.junit.jupiter.api.Assertions.assertTrue;

import blacklion.examples.v1.Oscillator.MassState;
import java.time.Duration;
import java.util.ArrayList;
import java.util.List;
import java.util.Optional;
import java.util.concurrent.CountDownLatch;
import java.util.concurrent.TimeUnit;
import org.junit.jupiter.api.Test;

/**
 * AsyncRouter's hand-over with the application, a test thread in the Delegate's place calling the
 * Router callbacks in a Delegate's order (the real Delegate's runs: tests/test_conformance.py).
 */
class AsyncRouterTest {
  static final long DT = 10;

  /** Plays the Delegate: ticks 0..ticks-1 of DT each, then finish(reason); records routeOut. */
  static final class Driver implements AsyncRouter.Host {
    final AsyncRouter r;
    final int ticks;
    final String reason;
    final boolean initialize;
    final List<List<String>> out = new ArrayList<>(); // per tick: what routeOut returned
    final List<Long> stepMs = new ArrayList<>();
    volatile Throwable failure; // what a callback threw (the Delegate would fail the node)
    volatile Integer failedAtTick;
    private Thread thread;
    private final CountDownLatch initialized = new CountDownLatch(1);
    private volatile boolean init;

    Driver(AsyncRouter r, int ticks, String reason, boolean initialize) {
      this.r = r;
      this.ticks = ticks;
      this.reason = reason;
      this.initialize = initialize;
    }

    @Override
    public void start() {
      thread = new Thread(this::run, "driver");
      thread.start();
    }

    private void run() {
      if (!initialize) { // the run ended before initialize (refused, controller lost)
        r.finish("aborted: refused");
        initialized.countDown();
        return;
      }
      r.afterInitialize(new Context("g", "{}", "ab", DT, 0, ticks, 1, 0));
      init = true;
      initialized.countDown();
      int k = 0;
      try {
        for (; k < ticks; k++) {
          List<String> names = new ArrayList<>();
          for (Publication p : r.routeOut(k * DT)) {
            names.add(p.name() + "=" + MassState.parseFrom(p.payload()).getPositionM());
          }
          out.add(names);
          r.routeIn(new Message("m1.state", "m1", k, k * DT, 0, "t", new byte[0], 1));
          long t0 = System.nanoTime();
          r.step(k * DT, DT);
          stepMs.add((System.nanoTime() - t0) / 1_000_000);
        }
        r.finish(reason);
      } catch (Throwable t) {
        failure = t;
        failedAtTick = k;
        r.finish("aborted: " + t);
      }
    }

    @Override
    public boolean waitInitialized() {
      try {
        initialized.await();
      } catch (InterruptedException e) {
        Thread.currentThread().interrupt();
      }
      return init;
    }

    @Override
    public int join() {
      try {
        thread.join();
      } catch (InterruptedException e) {
        Thread.currentThread().interrupt();
      }
      return failure == null ? Delegate.EXIT_OK : Delegate.EXIT_NODE_FAILURE;
    }
  }

  /** The C++ test node's ground: sends at each of atNs, then idles to the end. */
  static final class Ground extends AsyncRouter {
    final long[] atNs;
    final List<Long> sentAt = new ArrayList<>();
    long seen;
    Optional<String> reason;
    boolean lastWait = true;

    Ground(long... atNs) {
      this.atNs = atNs;
    }

    @Override
    public void main() throws InterruptedException {
      int i = 0;
      for (long t : atNs) {
        if (!waitUntil(t)) {
          break;
        }
        send("ground.cmd", MassState.newBuilder().setPositionM(i++).build());
        sentAt.add(simTimeNs());
      }
      lastWait = waitUntil(Long.MAX_VALUE / 2);
      while (pollInbox().isPresent()) {
        seen++;
      }
      reason = finished();
    }
  }

  @Test
  void lockStepSendsInTheTickAfterTheWaitedTimeOnEveryRun() {
    List<String> none = List.of();
    for (int run = 0; run < 50; run++) {
      Ground g = new Ground(30, 70);
      Driver d = new Driver(g, 10, "completed", true);
      assertEquals(Delegate.EXIT_OK, g.runWith(d));
      // step k sets sim time (k+1)*DT: the application sends then, routeOut of tick k+1 has it
      List<List<String>> want =
          List.of(
              none,
              none,
              none,
              List.of("ground.cmd=0.0"),
              none,
              none,
              none,
              List.of("ground.cmd=1.0"),
              none,
              none);
      assertEquals(want, d.out, "run " + run);
      assertEquals(List.of(30L, 70L), g.sentAt);
      assertEquals(10, g.seen);
      assertFalse(g.lastWait); // the run finished first
      assertEquals(Optional.of("completed"), g.reason);
      assertEquals(100, g.simTimeNs());
    }
  }

  @Test
  void waitUntilIsFalseWhenTheRunFinishesFirstAndFinishedHoldsTheReason() {
    Ground g = new Ground(1_000_000); // after the run's end
    Driver d = new Driver(g, 5, "aborted: node 'm1' failed", true);
    assertEquals(Delegate.EXIT_OK, g.runWith(d));
    assertTrue(g.sentAt.isEmpty());
    assertFalse(g.lastWait);
    assertEquals(Optional.of("aborted: node 'm1' failed"), g.reason);
    assertEquals(5, g.seen);
  }

  @Test
  void aRunEndedBeforeInitializeNeverStartsMain() {
    boolean[] ran = {false};
    AsyncRouter g =
        new AsyncRouter() {
          @Override
          public void main() {
            ran[0] = true;
          }
        };
    assertEquals(Delegate.EXIT_OK, g.runWith(new Driver(g, 3, "completed", false)));
    assertFalse(ran[0]);
    assertEquals(Optional.of("aborted: refused"), g.finished());
  }

  @Test
  void waitUntilTimesOutFalse() throws Exception {
    Ground g = new Ground();
    g.afterInitialize(new Context("g", "{}", "ab", DT, 40, 3, 1, 0));
    assertEquals(40, g.simTimeNs());
    assertTrue(g.waitUntil(40, Duration.ofMillis(10))); // reached already
    long t0 = System.nanoTime();
    assertFalse(g.waitUntil(50, Duration.ofMillis(100)));
    assertTrue(System.nanoTime() - t0 >= TimeUnit.MILLISECONDS.toNanos(100));
    assertEquals(Optional.empty(), g.finished());
    assertTrue(g.inboxEmpty());
  }

  @Test
  void aThrowableFromMainFailsTheNextStepNamingIt() {
    AsyncRouter g =
        new AsyncRouter() {
          @Override
          public void main() throws InterruptedException {
            waitUntil(30);
            throw new AssertionError("ground script bug"); // an Error, not an Exception
          }
        };
    Driver d = new Driver(g, 10, "completed", true);
    assertEquals(Delegate.EXIT_NODE_FAILURE, g.runWith(d));
    // step 2 reaches 30: the application throws, and that step (lock-step) reports it
    assertEquals(2, d.failedAtTick);
    assertTrue(d.failure instanceof IllegalStateException, d.failure.toString());
    assertEquals(
        "the application failed: java.lang.AssertionError: ground script bug",
        d.failure.getMessage());
    // and every later routeOut too
    Throwable again = assertThrows(IllegalStateException.class, () -> g.routeOut(30));
    assertTrue(again.getMessage().contains("ground script bug"));
  }

  @Test
  void anApplicationNotIdleIsWaitedForIdleWaitThenTockedAnyway() {
    CountDownLatch release = new CountDownLatch(1);
    AsyncRouter g =
        new AsyncRouter() {
          @Override
          public void main() throws InterruptedException {
            waitUntil(10);
            release.await(); // blocks outside waitUntil: not idle
          }
        };
    g.idleWait = Duration.ofMillis(200);
    Driver d = new Driver(g, 3, "completed", true);
    Thread t =
        new Thread(
            () -> {
              try {
                Thread.sleep(1000); // past the three steps' waits (600 ms): main() returns
              } catch (InterruptedException e) {
                Thread.currentThread().interrupt();
              }
              release.countDown();
            });
    t.start();
    assertEquals(Delegate.EXIT_OK, g.runWith(d));
    assertEquals(3, d.stepMs.size());
    for (long ms : d.stepMs) { // each step waited idleWait, then went on
      assertTrue(ms >= 190 && ms < 5000, d.stepMs.toString());
    }
  }

  @Test
  void withoutLockStepAStepDoesNotWait() {
    AsyncRouter g =
        new AsyncRouter() {
          @Override
          public void main() throws InterruptedException {
            while (finished().isEmpty()) {
              Thread.sleep(1); // not idle: a lock-step run would wait at every step
            }
          }
        };
    g.lockstep = false;
    g.idleWait = Duration.ofSeconds(30);
    Driver d = new Driver(g, 3, "completed", true);
    assertEquals(Delegate.EXIT_OK, g.runWith(d));
    for (long ms : d.stepMs) {
      assertTrue(ms < 5000, d.stepMs.toString());
    }
  }

  @Test
  void theDelegateRefusesAMismatchOfKindAndRouter() {
    Delegate.Options o = new Delegate.Options();
    o.kind = Kind.ASYNC;
    Router plain = new Router() {};
    IllegalArgumentException e =
        assertThrows(
            IllegalArgumentException.class,
            () -> new Delegate(plain, "n", "tcp://127.0.0.1:1", o));
    assertTrue(e.getMessage().contains("an async node needs an AsyncRouter"), e.getMessage());
    Delegate.Options s = new Delegate.Options();
    s.kind = Kind.SYNC;
    e =
        assertThrows(
            IllegalArgumentException.class,
            () -> new Delegate(new Ground(), "n", "tcp://127.0.0.1:1", s));
    assertTrue(e.getMessage().contains("runs as an async node, not sync"), e.getMessage());
    // no kind given: the router's
    Delegate d = new Delegate(new Ground(), "n", "tcp://127.0.0.1:1", new Delegate.Options());
    assertEquals(Kind.ASYNC, d.core().kind);
    d = new Delegate(plain, "n", "tcp://127.0.0.1:1", new Delegate.Options());
    assertEquals(Kind.SYNC, d.core().kind);
  }
}
