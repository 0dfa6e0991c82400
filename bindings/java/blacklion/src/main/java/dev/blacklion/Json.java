package dev.blacklion;

import java.util.ArrayList;
import java.util.LinkedHashMap;
import java.util.List;
import java.util.Map;

/**
 * A small JSON reader for {@code Initialize.config_json} (no dependency for it): objects become
 * {@code LinkedHashMap<String, Object>}, arrays {@code List<Object>}, strings String, numbers Long
 * (integers that fit) or Double, true/false Boolean, null null.
 */
public final class Json {
  private final String s;
  private int i;

  private Json(String s) {
    this.s = s;
  }

  /** The value of a JSON text; IllegalArgumentException if it is not JSON. */
  public static Object parse(String text) {
    Json j = new Json(text);
    j.ws();
    Object v = j.value();
    j.ws();
    if (j.i != j.s.length()) {
      throw j.fail("trailing characters");
    }
    return v;
  }

  /** {@code s} as a JSON string literal (quotes, backslashes and control characters escaped). */
  public static String quote(String s) {
    StringBuilder b = new StringBuilder("\"");
    for (char c : s.toCharArray()) {
      if (c == '"' || c == '\\') {
        b.append('\\').append(c);
      } else if (c < 0x20) {
        b.append(String.format("\\u%04x", (int) c));
      } else {
        b.append(c);
      }
    }
    return b.append('"').toString();
  }

  /** A number of a parsed JSON value as a double (Long or Double). */
  public static double toDouble(Object v, String what) {
    if (v instanceof Number) {
      return ((Number) v).doubleValue();
    }
    throw new IllegalArgumentException(what + " is not a number: " + v);
  }

  private IllegalArgumentException fail(String why) {
    return new IllegalArgumentException("bad JSON at " + i + ": " + why);
  }

  private void ws() {
    while (i < s.length() && " \t\r\n".indexOf(s.charAt(i)) >= 0) {
      i++;
    }
  }

  private boolean eat(String lit) {
    if (s.startsWith(lit, i)) {
      i += lit.length();
      return true;
    }
    return false;
  }

  private Object value() {
    if (i >= s.length()) {
      throw fail("unexpected end");
    }
    char c = s.charAt(i);
    if (c == '{') {
      i++;
      Map<String, Object> m = new LinkedHashMap<>();
      ws();
      if (eat("}")) {
        return m;
      }
      while (true) {
        ws();
        if (i >= s.length() || s.charAt(i) != '"') {
          throw fail("expected a key");
        }
        String k = string();
        ws();
        if (!eat(":")) {
          throw fail("expected ':'");
        }
        ws();
        m.put(k, value());
        ws();
        if (eat("}")) {
          return m;
        }
        if (!eat(",")) {
          throw fail("expected ',' or '}'");
        }
      }
    }
    if (c == '[') {
      i++;
      List<Object> l = new ArrayList<>();
      ws();
      if (eat("]")) {
        return l;
      }
      while (true) {
        ws();
        l.add(value());
        ws();
        if (eat("]")) {
          return l;
        }
        if (!eat(",")) {
          throw fail("expected ',' or ']'");
        }
      }
    }
    if (c == '"') {
      return string();
    }
    if (eat("true")) {
      return Boolean.TRUE;
    }
    if (eat("false")) {
      return Boolean.FALSE;
    }
    if (eat("null")) {
      return null;
    }
    if (eat("NaN")) {
      return Double.NaN; // Python's json writes these
    }
    if (eat("Infinity")) {
      return Double.POSITIVE_INFINITY;
    }
    if (eat("-Infinity")) {
      return Double.NEGATIVE_INFINITY;
    }
    return number();
  }

  private Object number() {
    int start = i;
    if (i < s.length() && s.charAt(i) == '-') {
      i++;
    }
    boolean integral = true;
    while (i < s.length()) {
      char c = s.charAt(i);
      if (c >= '0' && c <= '9') {
        i++;
      } else if (c == '.' || c == 'e' || c == 'E' || c == '+' || c == '-') {
        integral = false;
        i++;
      } else {
        break;
      }
    }
    String t = s.substring(start, i);
    if (t.isEmpty() || t.equals("-")) {
      throw fail("unexpected character");
    }
    try {
      if (integral) {
        try {
          return Long.parseLong(t);
        } catch (NumberFormatException e) {
          return Double.parseDouble(t);
        }
      }
      return Double.parseDouble(t);
    } catch (NumberFormatException e) {
      throw fail("bad number '" + t + "'");
    }
  }

  private String string() {
    i++; // the opening quote
    StringBuilder b = new StringBuilder();
    while (true) {
      if (i >= s.length()) {
        throw fail("unterminated string");
      }
      char c = s.charAt(i++);
      if (c == '"') {
        return b.toString();
      }
      if (c != '\\') {
        b.append(c);
        continue;
      }
      if (i >= s.length()) {
        throw fail("unterminated string");
      }
      char e = s.charAt(i++);
      switch (e) {
        case '"':
        case '\\':
        case '/':
          b.append(e);
          break;
        case 'b':
          b.append('\b');
          break;
        case 'f':
          b.append('\f');
          break;
        case 'n':
          b.append('\n');
          break;
        case 'r':
          b.append('\r');
          break;
        case 't':
          b.append('\t');
          break;
        case 'u':
          if (i + 4 > s.length()) {
            throw fail("bad \\u escape");
          }
          try {
            b.append((char) Integer.parseInt(s.substring(i, i + 4), 16));
          } catch (NumberFormatException x) {
            throw fail("bad \\u escape");
          }
          i += 4;
          break;
        default:
          throw fail("bad escape \\" + e);
      }
    }
  }
}
