package dev.blacklion.examples.oscillator;

import blacklion.examples.v1.Oscillator.MassState;
import dev.blacklion.Config;
import dev.blacklion.Context;
import dev.blacklion.Json;
import dev.blacklion.Message;
import dev.blacklion.Node;
import dev.blacklion.Publication;
import dev.blacklion.Router;
import dev.blacklion.Variable;
import java.util.List;
import java.util.Map;

/**
 * One mass of examples/oscillators as a Java node: the same arithmetic as oscillator.py, operation
 * for operation (Java evaluates doubles strictly, left to right, and never fuses a multiply-add),
 * so a run with it records the bytes of the all-Python run.
 */
public final class Mass extends Router {
  private static final List<String> KEYS =
      List.of("me", "other", "mass_kg", "k_wall_n_m", "k_couple_n_m", "x0_m", "v0_m_s", "substeps");

  private String out;
  private double massKg = 1.0;
  private double kWall = 1.0;
  private double kCouple = 0.5;
  private long substeps = 10;
  private double x;
  private double v;
  private double xOther;
  private boolean haveOther;

  private double accel(double x, double xo) {
    return (-kWall * x - kCouple * (x - xo)) / massKg;
  }

  /** RK4 over dtS in substeps steps with the other mass held at xOther. */
  private void advance(double dtS) {
    double h = dtS / substeps;
    double x = this.x;
    double v = this.v;
    double xo = xOther;
    for (long i = 0; i < substeps; i++) {
      double k1x = v;
      double k1v = accel(x, xo);
      double k2x = v + 0.5 * h * k1v;
      double k2v = accel(x + 0.5 * h * k1x, xo);
      double k3x = v + 0.5 * h * k2v;
      double k3v = accel(x + 0.5 * h * k2x, xo);
      double k4x = v + h * k3v;
      double k4v = accel(x + h * k3x, xo);
      x += h / 6 * (k1x + 2 * k2x + 2 * k3x + k4x);
      v += h / 6 * (k1v + 2 * k2v + 2 * k3v + k4v);
    }
    this.x = x;
    this.v = v;
  }

  @Override
  public void initialize(Context ctx) {
    Map<String, Object> cfg = ctx.config();
    try {
      Config.checkKeys(cfg, KEYS);
    } catch (Config.UnknownKeysException e) { // the words of oscillator.py (and of its twins)
      StringBuilder b = new StringBuilder();
      for (String k : e.keys()) {
        b.append(b.length() == 0 ? "" : ", ").append('\'').append(k).append('\'');
      }
      throw new IllegalArgumentException("unknown oscillator config keys: [" + b + "]");
    }
    String me = (String) cfg.getOrDefault("me", "m1");
    String other = (String) cfg.getOrDefault("other", "m2");
    massKg = Json.toDouble(cfg.getOrDefault("mass_kg", 1.0), "mass_kg");
    kWall = Json.toDouble(cfg.getOrDefault("k_wall_n_m", 1.0), "k_wall_n_m");
    kCouple = Json.toDouble(cfg.getOrDefault("k_couple_n_m", 0.5), "k_couple_n_m");
    Object n = cfg.getOrDefault("substeps", 10L);
    if (!(n instanceof Long)) {
      throw new IllegalArgumentException("substeps is not an integer: " + n);
    }
    substeps = (Long) n;
    x = Json.toDouble(cfg.getOrDefault("x0_m", 0.0), "x0_m");
    v = Json.toDouble(cfg.getOrDefault("v0_m_s", 0.0), "v0_m_s");
    out = me + ".state";
    provide(out, MassState.getDefaultInstance());
    want(other + ".state", MassState.getDefaultInstance());
    expose("x", Variable.float64(() -> x, val -> x = val));
    expose("v", Variable.float64(() -> v, val -> v = val));
    expose("k_couple_n_m", Variable.float64(() -> kCouple, val -> kCouple = val));
  }

  @Override
  public List<Publication> routeOut(long tNs) {
    return List.of(
        Publication.of(out, MassState.newBuilder().setPositionM(x).setVelocityMS(v).build()));
  }

  @Override
  public void routeIn(Message m) throws Exception {
    xOther = m.decode(MassState.parser()).getPositionM();
    haveOther = true;
  }

  @Override
  public void step(long tNs, long dtNs) {
    if (!haveOther) {
      throw new IllegalStateException("stepping without the other mass's state");
    }
    advance(dtNs / 1e9);
  }

  public static void main(String[] args) {
    System.exit(Node.runNode(new Mass(), args));
  }
}
