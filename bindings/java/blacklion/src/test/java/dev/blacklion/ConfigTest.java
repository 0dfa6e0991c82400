package dev.blacklion;

import static org.junit.jupiter.api.Assertions.assertEquals;
import static org.junit.jupiter.api.Assertions.assertThrows;

import java.util.List;
import java.util.Map;
import java.util.Set;
import org.junit.jupiter.api.Test;

class ConfigTest {
  private static final List<String> GROUND =
      List.of("subscribe", "publish", "at_s", "broken", "report");

  @Test
  void knownKeysAndNonePass() {
    Config.checkKeys(Map.of("publish", "x", "at_s", List.of()), GROUND);
    Config.checkKeys(Map.of(), GROUND);
    Config.checkKeys(Map.of(), Set.of());
  }

  @Test
  void namesTheFirstUnknownKeySortedAndTheKnownKeysSorted() {
    String json = "{\"zeta\": 1, \"at_s\": [1], \"publsh\": \"x\", \"Publish\": \"y\"}";
    Map<String, Object> cfg = new Context("g", json, "", 0, 0, 0, 0, 0).config();
    Config.UnknownKeysException e =
        assertThrows(Config.UnknownKeysException.class, () -> Config.checkKeys(cfg, GROUND));
    assertEquals(List.of("Publish", "publsh", "zeta"), e.keys()); // case matters, as in Go
    assertEquals(List.of("at_s", "broken", "publish", "report", "subscribe"), e.known());
    assertEquals(
        "config.Publish: unknown key (known: at_s, broken, publish, report, subscribe)",
        e.getMessage());
  }

  @Test
  void isAnIllegalArgumentAndANodeWithNoKeysRefusesAny() {
    IllegalArgumentException e =
        assertThrows(
            IllegalArgumentException.class, () -> Config.checkKeys(Map.of("x", 1), List.of()));
    assertEquals("config.x: unknown key (known: )", e.getMessage());
  }
}
