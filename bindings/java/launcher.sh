#!/bin/sh
# The example nodes (bindings/java/examples): made by `make bindings` as
# build/java/blacklion-java-oscillator, -listener, -ground (an async node), -null-node and
# -raw-rtt (the last two for bench/delegates.py), beside blacklion-examples.jar and lib/ (the jars it runs on, named by its
# manifest); the name the launcher is called by picks the main class.
here=$(cd "$(dirname "$0")" && pwd)
case $(basename "$0") in
  blacklion-java-listener) main=dev.blacklion.examples.listener.Listener ;;
  blacklion-java-ground) main=dev.blacklion.examples.ground.Ground ;;
  blacklion-java-null-node) main=dev.blacklion.examples.bench.NullNode ;;
  blacklion-java-raw-rtt) main=dev.blacklion.examples.bench.RawRoundTrip ;;
  *) main=dev.blacklion.examples.oscillator.Mass ;;
esac
java=java
if [ -n "${JAVA_HOME:-}" ] && [ -x "$JAVA_HOME/bin/java" ]; then java=$JAVA_HOME/bin/java; fi
exec "$java" -XX:+UseSerialGC -XX:TieredStopAtLevel=1 -Xss512k -cp "$here/blacklion-examples.jar" "$main" "$@"
