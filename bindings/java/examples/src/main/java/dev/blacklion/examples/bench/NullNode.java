package dev.blacklion.examples.bench;

import blacklion.bench.v1.Null.Blob;
import com.google.protobuf.ByteString;
import dev.blacklion.Config;
import dev.blacklion.Context;
import dev.blacklion.Message;
import dev.blacklion.Node;
import dev.blacklion.Publication;
import dev.blacklion.Router;
import java.util.List;
import java.util.Map;

/**
 * The null node (src/blacklion/nodes/null) as a Java node, for bench/delegates.py: publishes one
 * blacklion.bench.v1.Blob of {@code payload_bytes} zero bytes per tick as {@code publish} ("" =
 * "NAME.out"), receives the names of {@code subscribe}, and does nothing else. Config: the Python
 * node type's schema and defaults, {@code {"payload_bytes": 64, "publish": "", "subscribe": []}};
 * an unknown key fails initialize. Scenario: {@code command =
 * ["build/java/blacklion-java-null-node"]}.
 *
 * <p>With {@code BLACKLION_NULL_TIMED_FROM=W} in its environment it also times its ticks after
 * the first W (a JVM's warm-up: class loading, the JIT) and prints at the end {@code null-node
 * steady: K ticks, X us/tick}, K the ticks from its route_out of tick W to its last and X their
 * mean period, which bench/delegates.py reads from the node's log.
 */
public final class NullNode extends Router {
  private static final List<String> KEYS = List.of("payload_bytes", "publish", "subscribe");

  private Publication blob;
  private long received;
  private final long timedFrom = timedFrom();
  private long ticks;
  private long timedStart;
  private long last;

  @Override
  public void initialize(Context ctx) {
    long size = 64;
    String out = "";
    List<?> subs = List.of();
    Map<String, Object> cfg = ctx.config();
    Config.checkKeys(cfg, KEYS);
    for (Map.Entry<String, Object> e : cfg.entrySet()) {
      Object v = e.getValue();
      switch (e.getKey()) {
        case "payload_bytes":
          if (!(v instanceof Long) || (Long) v < 0 || (Long) v > Integer.MAX_VALUE) {
            throw new IllegalArgumentException("config.payload_bytes must be int >= 0");
          }
          size = (Long) v;
          break;
        case "publish":
          if (!(v instanceof String)) {
            throw new IllegalArgumentException("config.publish must be str");
          }
          out = (String) v;
          break;
        case "subscribe":
          if (!(v instanceof List) || !((List<?>) v).stream().allMatch(String.class::isInstance)) {
            throw new IllegalArgumentException("config.subscribe must be a list of str");
          }
          subs = (List<?>) v;
          break;
        default:
          throw new IllegalStateException("checkKeys let " + e.getKey() + " through");
      }
    }
    out = out.isEmpty() ? ctx.name() + ".out" : out;
    provide(out, Blob.getDefaultInstance());
    for (Object n : subs) {
      want((String) n, Blob.getDefaultInstance());
    }
    Blob b = Blob.newBuilder().setData(ByteString.copyFrom(new byte[(int) size])).build();
    blob = Publication.of(out, b);
  }

  @Override
  public List<Publication> routeOut(long tNs) {
    if (timedFrom >= 0) {
      last = System.nanoTime();
      if (ticks == timedFrom) {
        timedStart = last;
      }
    }
    ticks++;
    return List.of(blob);
  }

  @Override
  public void routeIn(Message m) {
    received++;
  }

  @Override
  public void finish(String reason) {
    long k = ticks - 1 - timedFrom;
    if (timedFrom >= 0 && k > 0) {
      double us = (last - timedStart) / 1e3 / k;
      System.out.printf("null-node steady: %d ticks, %.3f us/tick%n", k, us);
    }
  }

  private static long timedFrom() {
    String w = System.getenv("BLACKLION_NULL_TIMED_FROM");
    return w == null || w.isEmpty() ? -1 : Long.parseLong(w);
  }

  public static void main(String[] args) {
    System.exit(Node.runNode(new NullNode(), args));
  }
}
