# Yamcs server configuration for Black Lion (ground/yamcs/README.md).
#
# A template: the yamcs node (src/blacklion/nodes/yamcs/) copies etc/ into the run directory
# and fills in the placeholders such as @HTTP_PORT@ (ports picked free at start, paths in the run directory) before it
# starts `java org.yamcs.YamcsServer`. Nothing here is ever written by Yamcs.
services:
  - class: org.yamcs.http.HttpServer
    args:
      address: 127.0.0.1          # loopback only
      port: @HTTP_PORT@

dataDir: @DATA_DIR@               # in the run directory (or a temporary one), never the repo

instances:
  - blacklion

# the web interface's parameter tables (.par files) live in this filesystem bucket; the node
# writes them there from the mission database at start
buckets:
  - name: displays
    path: @DISPLAYS_DIR@

yamcs-web:
  tag: Black Lion

# no authentication: the server listens on 127.0.0.1 only
secretKey: blacklion-local-only
