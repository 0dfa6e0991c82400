package dev.blacklion;

import java.util.Collection;
import java.util.List;
import java.util.Map;
import java.util.TreeSet;

/**
 * A node's config keys checked against the ones it knows.
 *
 * <p>Why: a node reading its config ({@link Context#config}) by key would run a misspelt key on
 * its default without a word. {@link #checkKeys} refuses such a key in the words of the Python
 * node types (src/blacklion/fields.py) and of the other languages' helpers (Go's {@code
 * DecodeConfig}, Rust's {@code config::check_keys}): {@code config.KEY: unknown key (known: a, b,
 * c)}, the first unknown key in sorted order and the known keys sorted.
 */
public final class Config {
  private Config() {}

  /** {@link #checkKeys}'s refusal: the config's keys it does not know, and the known ones. */
  public static final class UnknownKeysException extends IllegalArgumentException {
    private static final long serialVersionUID = 1L;

    private final List<String> keys;
    private final List<String> known;

    UnknownKeysException(List<String> keys, List<String> known) {
      super("config." + keys.get(0) + ": unknown key (known: " + String.join(", ", known) + ")");
      this.keys = keys;
      this.known = known;
    }

    /** The unknown keys, sorted (never empty). */
    public List<String> keys() {
      return keys;
    }

    /** The known keys, sorted. */
    public List<String> known() {
      return known;
    }
  }

  /**
   * Refuses a key of {@code config} (the node's config table, {@link Context#config}) that
   * {@code known} does not hold.
   *
   * @throws UnknownKeysException naming the first unknown key (sorted) and the known keys
   */
  public static void checkKeys(Map<String, ?> config, Collection<String> known) {
    TreeSet<String> unknown = new TreeSet<>(config.keySet());
    unknown.removeAll(known);
    if (!unknown.isEmpty()) {
      throw new UnknownKeysException(List.copyOf(unknown), List.copyOf(new TreeSet<>(known)));
    }
  }
}
