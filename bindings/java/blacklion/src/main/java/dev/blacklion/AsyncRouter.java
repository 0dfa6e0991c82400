package dev.blacklion;

import java.time.Duration;
import java.util.ArrayDeque;
import java.util.ArrayList;
import java.util.List;
import java.util.Optional;
import java.util.concurrent.locks.Condition;
import java.util.concurrent.locks.ReentrantLock;

/**
 * For event-driven programs (a ground system): a node of kind async. The application is {@link
 * #main}, run on the calling thread by {@link #runWith} (what {@link Delegate#run} and {@link
 * Node#runNode} do for an AsyncRouter), while the Delegate runs on a thread of its own; they meet
 * in thread-safe queues. The application calls {@link #send} whenever it likes (published at the
 * next tick's routeOut), reads {@link #pollInbox} and blocks in {@link #waitUntil} to act at a sim
 * time.
 *
 * <p><b>Lock-step</b> ({@link #lockstep}, default true): after each step the Delegate waits until
 * the application is idle — blocked in waitUntil for a later time, or returned from main — before
 * it Tocks, so a scripted application sends in the same tick on every run. In lock-step mode block
 * only in waitUntil (never in Thread.sleep, a blocking read, ...): anything else is not idle, and
 * each step then waits {@link #idleWait}, warns and Tocks anyway. Set lockstep to false for an
 * application driven by a person or the wall clock.
 *
 * <p>A Throwable thrown by main() is a node failure: the Delegate's next routeOut or step throws
 * "the application failed: ...", the node sends {@code Error{NODE_FAILURE}} naming it and exits 1.
 * If the Delegate ends first (the run finished or was aborted), waitUntil returns false and {@link
 * #finished} holds the reason, so main() can return.
 *
 * <p>The Router callbacks routeOut, routeIn, step and finish are this class's (final); override
 * {@link #initialize} (declare provides and wants there or in the constructor) and {@link #main}.
 */
public abstract class AsyncRouter extends Router {
  /** Wait for the application to go idle after each step (set before the run starts). */
  public boolean lockstep = true;

  /**
   * How long a step waits for the application to go idle before it warns and Tocks anyway (keep it
   * below the scenario's tock_timeout).
   */
  public Duration idleWait = Duration.ofSeconds(5);

  private final ReentrantLock mu = new ReentrantLock();
  private final Condition changed = mu.newCondition();
  private final ArrayDeque<Publication> outbox = new ArrayDeque<>();
  private final ArrayDeque<Message> inbox = new ArrayDeque<>();
  private long simTimeNs;
  private String finished;
  private boolean appRunning;
  private String appError;
  private Long waitingFor;
  private volatile String nodeName = "async"; // the node's, once initialized (for the log)

  /** The application; started once initialize has returned. Default: nothing. */
  public void main() throws Exception {}

  /**
   * Runs the Delegate on its own thread and {@link #main} on this one (once initialize has
   * returned); returns the Delegate's exit code when both have ended.
   */
  public final int runWith(Delegate delegate) {
    return runWith(
        new Host() {
          @Override
          public void start() {
            delegate.start();
          }

          @Override
          public boolean waitInitialized() {
            return delegate.waitInitialized();
          }

          @Override
          public int join() {
            return delegate.join();
          }
        });
  }

  /** What runs the Router's callbacks on a thread of its own: a Delegate (or a test's driver). */
  interface Host {
    /** Starts the thread. */
    void start();

    /** Blocks until initialize has returned (true) or the run ended first (false). */
    boolean waitInitialized();

    /** Waits for the thread to end; its exit code. */
    int join();
  }

  final int runWith(Host host) {
    mu.lock();
    try {
      appRunning = true;
    } finally {
      mu.unlock();
    }
    host.start();
    try {
      if (host.waitInitialized()) { // main() may rely on initialize()
        main();
      }
    } catch (Throwable t) { // an Error too: the application's failure, not the JVM's exit
      String text = t.toString();
      System.err.println("[" + nodeName + "] ERROR: application main() failed: " + text);
      t.printStackTrace();
      System.err.flush();
      mu.lock();
      try {
        appError = text;
      } finally {
        mu.unlock();
      }
    }
    mu.lock();
    try {
      appRunning = false;
      changed.signalAll();
    } finally {
      mu.unlock();
    }
    return host.join();
  }

  /** Queues {@code msg} as {@code name}: serialized now, published at the next tick. */
  public final void send(String name, com.google.protobuf.Message msg) {
    send(Publication.of(name, msg));
  }

  /** Queues a publication (its payload serialized already). */
  public final void send(Publication publication) {
    mu.lock();
    try {
      outbox.add(publication);
    } finally {
      mu.unlock();
    }
  }

  /** The next received message, if any (never blocks). */
  public final Optional<Message> pollInbox() {
    mu.lock();
    try {
      return Optional.ofNullable(inbox.poll());
    } finally {
      mu.unlock();
    }
  }

  /** True if no received message waits in the inbox. */
  public final boolean inboxEmpty() {
    mu.lock();
    try {
      return inbox.isEmpty();
    } finally {
      mu.unlock();
    }
  }

  /** Blocks until sim time reaches {@code tNs}: true; false if the run finished first. */
  public final boolean waitUntil(long tNs) throws InterruptedException {
    return waitUntil(tNs, null);
  }

  /**
   * Blocks until sim time reaches {@code tNs}: true; false if the run finished first or {@code
   * timeout} (null: none) passed.
   */
  public final boolean waitUntil(long tNs, Duration timeout) throws InterruptedException {
    mu.lock();
    try {
      waitingFor = tNs;
      changed.signalAll();
      long left = timeout == null ? Long.MAX_VALUE : timeout.toNanos();
      try {
        while (simTimeNs < tNs && finished == null) {
          if (timeout == null) {
            changed.await();
          } else if (left <= 0) {
            break;
          } else {
            left = changed.awaitNanos(left);
          }
        }
      } finally {
        waitingFor = null;
      }
      return simTimeNs >= tNs;
    } finally {
      mu.unlock();
    }
  }

  /** Sim time reached: the run's start_time_ns once initialize has returned, then t + dt. */
  public final long simTimeNs() {
    mu.lock();
    try {
      return simTimeNs;
    } finally {
      mu.unlock();
    }
  }

  /** Empty while the run goes on, then the finish reason ("completed", "aborted: ..."). */
  public final Optional<String> finished() {
    mu.lock();
    try {
      return Optional.ofNullable(finished);
    } finally {
      mu.unlock();
    }
  }

  // --- the Router callbacks, on the Delegate's thread ---------------------------------------

  @Override
  final void afterInitialize(Context ctx) {
    mu.lock();
    try {
      simTimeNs = ctx.startTimeNs();
      nodeName = ctx.name();
    } finally {
      mu.unlock();
    }
  }

  private void throwAppError() {
    if (appError != null) {
      throw new IllegalStateException("the application failed: " + appError);
    }
  }

  @Override
  public final List<Publication> routeOut(long tNs) {
    mu.lock();
    try {
      throwAppError();
      List<Publication> out = new ArrayList<>(outbox);
      outbox.clear();
      return out;
    } finally {
      mu.unlock();
    }
  }

  @Override
  public final void routeIn(Message m) {
    mu.lock();
    try {
      inbox.add(m);
    } finally {
      mu.unlock();
    }
  }

  private boolean idle() {
    return !appRunning || (waitingFor != null && waitingFor > simTimeNs);
  }

  @Override
  public final void step(long tNs, long dtNs) throws InterruptedException {
    mu.lock();
    try {
      simTimeNs = tNs + dtNs;
      changed.signalAll();
      if (lockstep) {
        long left = idleWait.toNanos();
        while (!idle() && left > 0) {
          left = changed.awaitNanos(left);
        }
        if (!idle()) {
          System.err.println(
              "["
                  + nodeName
                  + "] WARNING: application not idle "
                  + idleWait.toMillis()
                  + " ms after t="
                  + simTimeNs
                  + " ns; tocking anyway (lock-step lost)");
          System.err.flush();
        }
      }
      throwAppError();
    } finally {
      mu.unlock();
    }
  }

  @Override
  public final void finish(String reason) {
    mu.lock();
    try {
      finished = reason;
      changed.signalAll();
    } finally {
      mu.unlock();
    }
  }

}
