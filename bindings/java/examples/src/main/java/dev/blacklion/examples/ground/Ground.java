package dev.blacklion.examples.ground;

import blacklion.examples.v1.Oscillator.MassState;
import dev.blacklion.AsyncRouter;
import dev.blacklion.Config;
import dev.blacklion.Context;
import dev.blacklion.Json;
import dev.blacklion.Node;
import java.io.IOException;
import java.nio.charset.StandardCharsets;
import java.nio.file.Files;
import java.nio.file.Path;
import java.time.Duration;
import java.util.ArrayList;
import java.util.List;
import java.util.Map;
import java.util.StringJoiner;

/**
 * An async node (a ground system's script), the twin of the C++ test node's {@code ground} role
 * (cpp/tests/test_node.cpp): from its own thread it sends {@code publish} ("ground.cmd") =
 * MassState(position_m = i, velocity_m_s = sim time in s) when sim time reaches each of {@code
 * at_s}, receives the names of {@code subscribe} (MassState), and at the end writes {@code
 * {"reason", "seen", "sent_at_ns"}} to {@code report} (if given): the finish reason, how many
 * messages it received, the sim times it sent at. With {@code broken = true} (the C++ {@code
 * broken-ground}) its application throws at 0.3 s: a node failure. Another config key fails
 * initialize ({@link Config#checkKeys}). Scenario: {@code kind = "async"}, {@code command =
 * ["build/java/blacklion-java-ground"]}.
 */
public final class Ground extends AsyncRouter {
  private static final List<String> KEYS =
      List.of("publish", "subscribe", "at_s", "report", "broken");
  private static final Duration WAIT = Duration.ofSeconds(60);

  private String out = "ground.cmd";
  private final List<Long> atNs = new ArrayList<>();
  private String report;
  private boolean broken;

  @Override
  public void initialize(Context ctx) {
    Map<String, Object> cfg = ctx.config();
    Config.checkKeys(cfg, KEYS);
    for (Map.Entry<String, Object> e : cfg.entrySet()) {
      Object v = e.getValue();
      switch (e.getKey()) {
        case "publish":
          out = string(v, "publish");
          break;
        case "subscribe":
          for (Object n : list(v, "subscribe")) {
            want(string(n, "subscribe[]"), MassState.getDefaultInstance());
          }
          break;
        case "at_s":
          for (Object t : list(v, "at_s")) {
            atNs.add((long) (Json.toDouble(t, "config.at_s[]") * 1e9));
          }
          break;
        case "report":
          report = string(v, "report");
          break;
        case "broken":
          if (!(v instanceof Boolean)) {
            throw new IllegalArgumentException("config.broken must be a bool");
          }
          broken = (Boolean) v;
          break;
        default:
          throw new IllegalStateException("checkKeys let " + e.getKey() + " through");
      }
    }
    provide(out, MassState.getDefaultInstance());
  }

  private static String string(Object v, String what) {
    if (!(v instanceof String)) {
      throw new IllegalArgumentException("config." + what + " must be a string");
    }
    return (String) v;
  }

  private static List<?> list(Object v, String what) {
    if (!(v instanceof List)) {
      throw new IllegalArgumentException("config." + what + " must be a list");
    }
    return (List<?>) v;
  }

  @Override
  public void main() throws InterruptedException, IOException {
    if (broken) {
      waitUntil(300_000_000L, WAIT);
      throw new IllegalStateException("ground script bug");
    }
    List<Long> sent = new ArrayList<>();
    int i = 0;
    for (long t : atNs) {
      if (!waitUntil(t, WAIT)) {
        break;
      }
      send(out, MassState.newBuilder().setPositionM(i++).setVelocityMS(simTimeNs() / 1e9).build());
      sent.add(simTimeNs());
    }
    waitUntil(1L << 62, WAIT); // idle to the end of the run
    long seen = 0;
    while (pollInbox().isPresent()) {
      seen++;
    }
    if (report != null) {
      StringJoiner at = new StringJoiner(", ", "[", "]");
      sent.forEach(t -> at.add(Long.toString(t)));
      String json =
          "{\"reason\": "
              + Json.quote(finished().orElse(""))
              + ", \"seen\": "
              + seen
              + ", \"sent_at_ns\": "
              + at
              + "}";
      Files.writeString(Path.of(report), json, StandardCharsets.UTF_8);
    }
  }

  public static void main(String[] args) {
    System.exit(Node.runNode(new Ground(), args));
  }
}
