package dev.blacklion;

import java.io.IOException;
import java.nio.file.Files;
import java.nio.file.Path;
import java.util.regex.Matcher;
import java.util.regex.Pattern;
import org.zeromq.ZMQ;

/**
 * A node's command line and environment, as the Python {@code run_node} and the Go binding's
 * RunNode: {@code --controller ADDR --name NAME [--kind K] [--timeout S] [--token-file F]} (or
 * {@code --flag=value}); BLACKLION_CONTROLLER and BLACKLION_NODE_NAME otherwise.
 */
public final class Node {
  private Node() {}

  /** The parsed command line ({@code kind} null if not given: the router's). */
  public record Args(String name, String controller, String tokenFile, Kind kind, long timeoutMs) {}

  /** Reads the command line; other arguments are refused (IllegalArgumentException). */
  public static Args parseArgs(String[] argv) {
    String name = null;
    String controller = null;
    String tokenFile = null;
    Kind kind = null;
    long timeoutMs = 30_000;
    for (int i = 0; i < argv.length; i++) {
      String key = argv[i];
      String val;
      int eq = key.indexOf('=');
      if (eq >= 0) {
        val = key.substring(eq + 1);
        key = key.substring(0, eq);
      } else {
        if (i + 1 >= argv.length) {
          throw new IllegalArgumentException(key + " needs a value");
        }
        val = argv[++i];
      }
      switch (key) {
        case "--controller":
          controller = val;
          break;
        case "--name":
          name = val;
          break;
        case "--token-file":
          tokenFile = val;
          break;
        case "--kind":
          kind = Kind.parse(val);
          break;
        case "--timeout":
          try {
            timeoutMs = (long) (Double.parseDouble(val) * 1000);
          } catch (NumberFormatException e) {
            throw new IllegalArgumentException(
                "--timeout: '" + val + "' is not a number of seconds");
          }
          break;
        default:
          throw new IllegalArgumentException("unknown argument " + key);
      }
    }
    if (controller == null || controller.isEmpty()) {
      controller = System.getenv("BLACKLION_CONTROLLER");
    }
    if (name == null || name.isEmpty()) {
      name = System.getenv("BLACKLION_NODE_NAME");
    }
    if (name == null || name.isEmpty() || controller == null || controller.isEmpty()) {
      throw new IllegalArgumentException(
          "give --name and --controller (or BLACKLION_NODE_NAME, BLACKLION_CONTROLLER)");
    }
    return new Args(name, controller, tokenFile, kind, timeoutMs);
  }

  private static String env(String k) {
    String v = System.getenv(k);
    return v == null ? "" : v;
  }

  /**
   * The node's token: BLACKLION_NODE_TOKEN, else the file {@code tokenFile} names, else the file
   * BLACKLION_NODE_TOKEN_FILE names; "" if none is set.
   */
  public static String tokenFromEnv(String tokenFile) throws IOException {
    String t = env("BLACKLION_NODE_TOKEN");
    if (!t.isEmpty()) {
      return t;
    }
    if (tokenFile == null || tokenFile.isEmpty()) {
      tokenFile = env("BLACKLION_NODE_TOKEN_FILE");
    }
    if (tokenFile.isEmpty()) {
      return "";
    }
    String s;
    try {
      s = Files.readString(Path.of(tokenFile)).strip();
    } catch (IOException e) {
      throw new IOException(tokenFile + ": cannot read a token (" + e + ")");
    }
    if (s.isEmpty() || s.length() > 255 || s.matches("(?s).*\\s.*")) {
      throw new IOException(tokenFile + ": not a token (one word of 1..255 characters)");
    }
    return s;
  }

  private static final Pattern CERT_KEY =
      Pattern.compile("^\\s*(public|secret)-key\\s*=\\s*\"([^\"]{40})\"", Pattern.MULTILINE);

  private static String certKey(String text, String which) {
    Matcher m = CERT_KEY.matcher(text);
    while (m.find()) {
      if (m.group(1).equals(which)) {
        return m.group(2);
      }
    }
    return null;
  }

  private static byte[] z85(String key, String what) throws IOException {
    byte[] b = ZMQ.Curve.z85Decode(key);
    if (b == null || b.length != 32) {
      throw new IOException(what + ": not a Z85 CURVE key");
    }
    return b;
  }

  /**
   * CURVE keys from BLACKLION_CURVE_SERVER_KEY (the controller's public key: Z85, or a ZeroMQ
   * certificate file) and BLACKLION_CURVE_KEY (this node's {@code .key_secret} file, or {@code
   * PUBLIC,SECRET} in Z85); null if neither is set.
   */
  public static Delegate.Curve curveFromEnv() throws IOException {
    String server = env("BLACKLION_CURVE_SERVER_KEY");
    String key = env("BLACKLION_CURVE_KEY");
    if (server.isEmpty() && key.isEmpty()) {
      return null;
    }
    if (server.isEmpty() || key.isEmpty()) {
      throw new IOException(
          "CURVE needs both the controller's public key and this node's key pair");
    }
    String serverZ85 = server;
    if (!(server.length() == 40 && !Files.exists(Path.of(server)))) {
      serverZ85 = certKey(Files.readString(Path.of(server)), "public");
      if (serverZ85 == null) {
        throw new IOException(server + ": cannot read a public key");
      }
    }
    String pub;
    String sec;
    if (key.length() == 81 && key.charAt(40) == ',') {
      pub = key.substring(0, 40);
      sec = key.substring(41);
    } else {
      String text = Files.readString(Path.of(key));
      pub = certKey(text, "public");
      sec = certKey(text, "secret");
      if (pub == null || sec == null) {
        throw new IOException(key + ": has no key pair (use the .key_secret file)");
      }
    }
    return new Delegate.Curve(
        z85(serverZ85, "BLACKLION_CURVE_SERVER_KEY"),
        z85(pub, "BLACKLION_CURVE_KEY"),
        z85(sec, "BLACKLION_CURVE_KEY"));
  }

  /**
   * Runs {@code router} as a node to the end of the run; returns the exit code for System.exit (see
   * {@link Delegate#EXIT_OK} and the others). An {@link AsyncRouter} is an async node (its main()
   * on this thread, the Delegate on its own); any other Router is sync unless {@code --kind} says
   * listener.
   */
  public static int runNode(Router router, String[] argv) {
    Delegate d;
    try {
      Args a = parseArgs(argv);
      Delegate.Options o = new Delegate.Options();
      o.kind = a.kind();
      o.connectTimeoutMs = a.timeoutMs();
      o.curve = curveFromEnv();
      o.token = o.curve == null ? tokenFromEnv(a.tokenFile()) : "";
      o.batched = !"0".equals(System.getenv("BLACKLION_BATCHED"));
      d = new Delegate(router, a.name(), a.controller(), o);
    } catch (IOException | RuntimeException e) {
      System.err.println("run_node: " + e.getMessage());
      return Delegate.EXIT_NODE_FAILURE;
    }
    return d.run();
  }
}
