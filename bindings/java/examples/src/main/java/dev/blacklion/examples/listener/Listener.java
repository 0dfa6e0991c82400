package dev.blacklion.examples.listener;

import blacklion.examples.v1.Oscillator.MassState;
import dev.blacklion.Context;
import dev.blacklion.Json;
import dev.blacklion.Message;
import dev.blacklion.Node;
import dev.blacklion.Router;
import java.util.List;
import java.util.Map;
import java.util.TreeMap;

/**
 * A listener node (run it with {@code --kind listener}): subscribes to the names of its config
 * ({@code { names = [...] }}, each a MassState), is never waited for, and at the end prints one
 * JSON line to stdout: how many messages of each name it got, the newest tick it saw and how many
 * Ticks it stepped (tests/test_java.py reads it).
 */
public final class Listener extends Router {
  private final TreeMap<String, Long> got = new TreeMap<>();
  private long newestTick;
  private long steps;

  @Override
  public void initialize(Context ctx) {
    Object names = ctx.config().get("names");
    if (!(names instanceof List)) {
      throw new IllegalArgumentException("config: give names = [...]");
    }
    for (Object n : (List<?>) names) {
      if (!(n instanceof String)) {
        throw new IllegalArgumentException("config: names are strings, not " + n);
      }
      want((String) n, MassState.getDefaultInstance());
    }
  }

  @Override
  public void routeIn(Message m) {
    got.merge(m.name(), 1L, Long::sum);
    newestTick = Math.max(newestTick, m.tick());
  }

  @Override
  public void step(long tNs, long dtNs) {
    steps++;
  }

  @Override
  public void finish(String reason) {
    StringBuilder b =
        new StringBuilder("{\"reason\": ").append(Json.quote(reason)).append(", \"got\": {");
    String sep = "";
    for (Map.Entry<String, Long> e : got.entrySet()) {
      b.append(sep).append(Json.quote(e.getKey())).append(": ").append(e.getValue());
      sep = ", ";
    }
    b.append("}, \"newest_tick\": ").append(newestTick).append(", \"steps\": ").append(steps);
    System.out.println(b.append('}'));
  }

  public static void main(String[] args) {
    System.exit(Node.runNode(new Listener(), args));
  }
}
