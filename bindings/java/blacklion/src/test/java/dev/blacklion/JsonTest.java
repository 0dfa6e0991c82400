package dev.blacklion;

import static org.junit.jupiter.api.Assertions.assertEquals;
import static org.junit.jupiter.api.Assertions.assertThrows;

import java.util.Arrays;
import java.util.List;
import java.util.Map;
import org.junit.jupiter.api.Test;

class JsonTest {
  @Test
  void readsWhatPythonsJsonWrites() {
    Object v =
        Json.parse(
            "{\"a\": 1, \"b\": -2.5e-3, \"c\": [true, false, null], \"d\": \"x\\\"\\u00e9\\n\","
                + " \"e\": {}, \"f\": 1.0, \"g\": NaN}");
    Map<?, ?> m = (Map<?, ?>) v;
    assertEquals(List.of("a", "b", "c", "d", "e", "f", "g"), List.copyOf(m.keySet()));
    assertEquals(1L, m.get("a"));
    assertEquals(-2.5e-3, m.get("b"));
    assertEquals(Arrays.asList(true, false, null), m.get("c"));
    assertEquals("x\"\u00e9\n", m.get("d"));
    assertEquals(Map.of(), m.get("e"));
    assertEquals(1.0, m.get("f"));
    assertEquals(Double.NaN, m.get("g"));
    assertEquals(123456789012345678L, Json.parse("123456789012345678"));
  }

  @Test
  void quoteWritesAStringItReadsBack() {
    String s = "a\"b\\c\n\u0001 é";
    assertEquals("\"a\\\"b\\\\c\\u000a\\u0001 é\"", Json.quote(s));
    assertEquals(s, Json.parse(Json.quote(s)));
  }

  @Test
  void refusesWhatIsNotJson() {
    for (String bad : new String[] {"", "{", "{\"a\" 1}", "[1,]x", "\"open", "{1: 2}", "-"}) {
      assertThrows(IllegalArgumentException.class, () -> Json.parse(bad), bad);
    }
  }
}
