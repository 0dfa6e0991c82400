package dev.blacklion;

import blacklion.v1.ControlOuterClass.Inspect;
import blacklion.v1.ControlOuterClass.InspectReply;
import blacklion.v1.ControlOuterClass.VariableInfo;
import com.google.protobuf.DescriptorProtos.FileDescriptorSet;
import com.google.protobuf.Descriptors.Descriptor;
import com.google.protobuf.Descriptors.FileDescriptor;
import java.util.ArrayList;
import java.util.Collection;
import java.util.Collections;
import java.util.Comparator;
import java.util.HashSet;
import java.util.List;
import java.util.Map;
import java.util.Set;
import java.util.SortedMap;
import java.util.TreeMap;

/**
 * The node-specific code. The Delegate calls, in this order: {@link #initialize} once; then per
 * tick {@link #routeOut} → {@link #routeIn} (per message, sorted by (publisher, seq)) → {@link
 * #step}; {@link #finish} once, also when the run is aborted. An exception thrown by any of them
 * fails the node ({@code Error{NODE_FAILURE}}, exit code 1). A sync node calls tick k+1's routeOut
 * right after tick k's step: the same state, sent one hop earlier.
 *
 * <p>Declare what the node publishes and wants with {@link #provide} and {@link #want} (in the
 * constructor or in initialize), and the variables {@code blacklion ctl} may peek and poke while
 * the run is halted with {@link #expose}.
 *
 * <p>For an event-driven program with a thread of its own (a node of kind async) subclass {@link
 * AsyncRouter} instead.
 */
public abstract class Router {
  private final TreeMap<String, Descriptor> provides = new TreeMap<>();
  private final TreeMap<String, Descriptor> wants = new TreeMap<>();
  private final TreeMap<String, Variable> variables = new TreeMap<>();

  /** This node publishes {@code name} as the type of {@code prototype} (any instance). */
  protected final void provide(String name, com.google.protobuf.Message prototype) {
    provides.put(name, prototype.getDescriptorForType());
  }

  /** This node receives {@code name} as the type of {@code prototype}. */
  protected final void want(String name, com.google.protobuf.Message prototype) {
    wants.put(name, prototype.getDescriptorForType());
  }

  /** A variable {@code blacklion ctl peek|poke} can reach while the run is halted. */
  protected final void expose(String name, Variable v) {
    variables.put(name, v);
  }

  /** Message name to type, of what this node publishes. */
  public final SortedMap<String, Descriptor> provides() {
    return Collections.unmodifiableSortedMap(provides);
  }

  /** Message name to type, of what this node receives. */
  public final SortedMap<String, Descriptor> wants() {
    return Collections.unmodifiableSortedMap(wants);
  }

  /** The exposed variables by name. */
  public final SortedMap<String, Variable> variables() {
    return Collections.unmodifiableSortedMap(variables);
  }

  /** Once, after Initialize: the config, seed and times of the run. */
  public void initialize(Context ctx) throws Exception {}

  /** Called by the Delegate right after {@link #initialize} returned (AsyncRouter uses it). */
  void afterInitialize(Context ctx) {}

  /** This node's messages of the tick starting at {@code tNs}. */
  public List<Publication> routeOut(long tNs) throws Exception {
    return List.of();
  }

  /** One received message of the tick (all of them before {@link #step}). */
  public void routeIn(Message m) throws Exception {}

  /** Advance the model from {@code tNs} to {@code tNs + dtNs}. */
  public void step(long tNs, long dtNs) throws Exception {}

  /**
   * A publisher was dropped from the run: {@code names} (what this node takes from it) do not
   * arrive again unless it rejoins. Called once, before that tick's routeIn calls.
   */
  public void stale(String publisher, List<String> names) throws Exception {}

  /** Once at the end: "completed", or "aborted: why". */
  public void finish(String reason) {}

  InspectReply inspect(Inspect in) {
    InspectReply.Builder r = InspectReply.newBuilder().setId(in.getId());
    switch (in.getOp()) {
      case INSPECT_OP_LIST:
        r.setOk(true);
        variables.forEach(
            (n, v) ->
                r.addVariables(
                    VariableInfo.newBuilder()
                        .setName(n)
                        .setType(v.type())
                        .setValue(v.get().get())
                        .setWritable(v.set() != null)));
        return r.build();
      case INSPECT_OP_PEEK:
      case INSPECT_OP_POKE:
        break;
      default:
        return r.setError("unknown inspect operation").build();
    }
    String name = in.getVariable();
    Variable v = variables.get(name);
    if (v == null) {
      String known = variables.isEmpty() ? "none" : String.join(", ", variables.keySet());
      return r.setError("no variable '" + name + "' (variables: " + known + ")").build();
    }
    boolean poke = in.getOp() == blacklion.v1.ControlOuterClass.InspectOp.INSPECT_OP_POKE;
    try {
      if (poke) {
        if (v.set() == null) {
          return r.setError("variable '" + name + "' is read-only").build();
        }
        try {
          v.set().set(in.getValue());
        } catch (IllegalArgumentException e) {
          return r.setError(
                  "bad value type: variable '"
                      + name
                      + "' is "
                      + v.type()
                      + ", '"
                      + in.getValue()
                      + "' is not a "
                      + v.type())
              .build();
        }
      }
      return r.setOk(true)
          .setVariable(
              VariableInfo.newBuilder()
                  .setName(name)
                  .setType(v.type())
                  .setValue(v.get().get())
                  .setWritable(poke))
          .build();
    } catch (RuntimeException e) {
      return r.setError(e.getClass().getSimpleName() + ": " + e.getMessage()).build();
    }
  }

  /**
   * The serialized FileDescriptorSet of the types with their dependencies (dependencies first, each
   * file once): MatchReply.descriptor_set.
   */
  public static byte[] descriptorSet(Collection<Descriptor> types) {
    List<Descriptor> sorted = new ArrayList<>(types);
    sorted.sort(Comparator.comparing(Descriptor::getFullName));
    FileDescriptorSet.Builder fds = FileDescriptorSet.newBuilder();
    Set<String> seen = new HashSet<>();
    for (Descriptor t : sorted) {
      addFile(t.getFile(), fds, seen);
    }
    return fds.build().toByteArray();
  }

  private static void addFile(FileDescriptor fd, FileDescriptorSet.Builder fds, Set<String> seen) {
    if (seen.contains(fd.getName())) {
      return;
    }
    for (FileDescriptor dep : fd.getDependencies()) {
      addFile(dep, fds, seen);
    }
    seen.add(fd.getName());
    fds.addFile(fd.toProto());
  }

  static Map<String, String> typeNames(Map<String, Descriptor> m) {
    TreeMap<String, String> out = new TreeMap<>();
    m.forEach((n, d) -> out.put(n, d.getFullName()));
    return out;
  }
}
