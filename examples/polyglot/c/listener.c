/* A listener node in C, on libblacklion's C API: it subscribes to the names of
 * its config (`{ names = [...] }`), is never waited for, and at the end prints
 * one JSON line to stdout: how many messages of each name it got, the newest
 * tick it saw and how many Ticks it stepped (the Go, Java and Rust listeners'
 * line; tests/test_conformance.py reads it). */
#include <blacklion/blacklion.h>

#include <ctype.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#ifndef BL_TYPES_FILE
#define BL_TYPES_FILE "oscillator.binpb"
#endif

#define MASS_TYPE "blacklion.examples.v1.MassState"
#define MAX_NAMES 32

typedef struct {
  char name[MAX_NAMES][129];
  unsigned long long got[MAX_NAMES];
  size_t n;
  unsigned long long newest_tick, steps;
} listener;

/* The strings of config.names into l; -1 (and why in err) if there are none. */
static int parse_names(const char *json, listener *l, char *err, size_t n) {
  const char *s = strstr(json, "\"names\"");
  if (!s || !(s = strchr(s, '[')))
    return snprintf(err, n, "config: give names = [...]"), -1;
  for (s++; *s && *s != ']'; s++) {
    if (isspace((unsigned char)*s) || *s == ',')
      continue;
    if (*s != '"' || l->n == MAX_NAMES)
      return snprintf(err, n, "config.names: at most %d strings", MAX_NAMES),
             -1;
    size_t i = 0;
    for (s++; *s && *s != '"'; s++) {
      if (*s == '\\' || i + 1 >= sizeof l->name[0])
        return snprintf(err, n, "config.names: a name too long"), -1;
      l->name[l->n][i++] = *s;
    }
    l->name[l->n++][i] = 0;
  }
  return l->n ? 0 : (snprintf(err, n, "config.names: empty"), -1);
}

static int on_initialize(void *user, bl_router *r, const bl_context *ctx) {
  listener *l = user;
  char err[200];
  if (parse_names(ctx->config_json, l, err, sizeof err))
    return bl_fail(r, err), 1;
  for (size_t i = 0; i < l->n; i++)
    if (bl_want(r, l->name[i], MASS_TYPE))
      return bl_fail(r, bl_last_error()), 1;
  return 0;
}

static int on_route_in(void *user, bl_router *r, const bl_message *msg) {
  listener *l = user;
  (void)r;
  for (size_t i = 0; i < l->n; i++)
    if (!strcmp(l->name[i], msg->name))
      l->got[i]++;
  if (msg->tick > l->newest_tick)
    l->newest_tick = msg->tick;
  return 0;
}

static int on_step(void *user, bl_router *r, int64_t t_ns, int64_t dt_ns) {
  (void)r, (void)t_ns, (void)dt_ns;
  ((listener *)user)->steps++;
  return 0;
}

static void on_finish(void *user, const char *reason) {
  listener *l = user;
  printf("{\"reason\": \"%s\", \"got\": {", reason);
  const char *sep = "";
  for (size_t i = 0; i < l->n; i++) {
    if (l->got[i]) {
      printf("%s\"%s\": %llu", sep, l->name[i], l->got[i]);
      sep = ", ";
    }
  }
  printf("}, \"newest_tick\": %llu, \"steps\": %llu}\n", l->newest_tick,
         l->steps);
  fflush(stdout);
}

int main(int argc, char **argv) {
  static listener l;
  const char *types = getenv("BLACKLION_C_TYPES");
  if (bl_load_types_file(types && *types ? types : BL_TYPES_FILE) != BL_OK) {
    fprintf(stderr, "listener: %s\n", bl_last_error());
    return BL_EXIT_NODE_FAILURE;
  }
  bl_callbacks cb;
  memset(&cb, 0, sizeof cb);
  cb.user = &l;
  cb.initialize = on_initialize;
  cb.route_in = on_route_in;
  cb.step = on_step;
  cb.finish = on_finish;
  return bl_run_node(&cb, BL_KIND_LISTENER, argc, (const char *const *)argv);
}
