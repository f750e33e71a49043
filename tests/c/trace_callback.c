/* The event trace through the C ABI: a callback set with fms_sim_set_trace
 * receives every event of a shift in order. The shift is driven by a simple
 * rule (each pending robot takes its first feasible action) through
 * fms_sim_act on even epochs and fms_sim_act_epoch on odd ones (the first
 * pending robot's first feasible action, the others wait), and the events
 * are printed one per line for tests/c_abi.rs to compare with the Rust
 * simulator's trace of the same seed and decisions:
 *
 *   event <t> <kind name> <machine> <robot> <product> <buffer> <from> <to>
 *         <action> <status> <epoch>
 *
 * Usage: trace_callback LINE.yaml SEED */
#include "fmsched.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static void *read_file(const char *path, size_t *len) {
    FILE *f = fopen(path, "rb");
    char *buf;
    long n;
    if (!f) return NULL;
    if (fseek(f, 0, SEEK_END) != 0 || (n = ftell(f)) < 0 || fseek(f, 0, SEEK_SET) != 0) {
        fclose(f);
        return NULL;
    }
    buf = malloc((size_t)n + 1);
    if (buf && fread(buf, 1, (size_t)n, f) != (size_t)n) {
        free(buf);
        buf = NULL;
    }
    fclose(f);
    if (buf) *len = (size_t)n;
    return buf;
}

struct counts {
    unsigned long events;
    unsigned long small_struct; /* events whose struct_size was too small */
};

static void on_event(void *user_data, const FmsTraceEvent *e) {
    struct counts *c = user_data;
    c->events++;
    if (e->struct_size < sizeof *e) {
        c->small_struct++;
        return;
    }
    printf("event %.17g %s %d %d %d %d %d %d %d %d %llu\n", e->time_s,
           fms_trace_kind_name(e->kind), e->machine, e->robot, e->product, e->buffer, e->from,
           e->to, e->action, e->status, (unsigned long long)e->epoch);
}

#define FAIL(what)                                                                       \
    do {                                                                                 \
        fprintf(stderr, "trace_callback: %s failed: %s\n", what, fms_last_error());     \
        return 1;                                                                        \
    } while (0)

int main(int argc, char **argv) {
    FmsLine *line = NULL;
    FmsSim *sim = NULL;
    FmsLineInfo info;
    struct counts c = {0, 0};
    size_t len = 0;
    char *yaml;
    unsigned long long seed;
    uint32_t robots[64], acts[64];
    uint8_t mask[4096];
    FmsStep step = {0.0, 0.0, 0};
    unsigned long epoch = 0, silent = 0;
    if (argc < 3) {
        fprintf(stderr, "usage: trace_callback LINE.yaml SEED\n");
        return 2;
    }
    seed = strtoull(argv[2], NULL, 10);
    yaml = read_file(argv[1], &len);
    if (!yaml) {
        fprintf(stderr, "trace_callback: cannot read %s\n", argv[1]);
        return 2;
    }
    if (fms_line_from_yaml(yaml, len, &line) != FMS_OK) FAIL("fms_line_from_yaml");
    free(yaml);
    info.struct_size = sizeof info;
    if (fms_line_info(line, &info) != FMS_OK) FAIL("fms_line_info");
    if (info.n_robots > 64 || info.n_actions > sizeof mask) {
        fprintf(stderr, "trace_callback: line too large for this test\n");
        return 2;
    }
    if (fms_sim_new(line, seed, &sim) != FMS_OK) FAIL("fms_sim_new");
    if (fms_sim_set_trace(NULL, on_event, &c) != FMS_NULL_ARGUMENT) return 1;
    /* Nothing is delivered before the callback is set, nor after it is
       cleared. */
    if (fms_sim_set_trace(sim, on_event, &c) != FMS_OK) FAIL("fms_sim_set_trace");
    if (fms_sim_set_trace(sim, NULL, NULL) != FMS_OK) FAIL("fms_sim_set_trace(NULL)");
    if (fms_sim_reset(sim, seed) != FMS_OK) FAIL("fms_sim_reset");
    silent = c.events;
    if (fms_sim_set_trace(sim, on_event, &c) != FMS_OK) FAIL("fms_sim_set_trace");
    if (fms_sim_reset(sim, seed) != FMS_OK) FAIL("fms_sim_reset");
    while (!step.done) {
        size_t n = 0, k;
        if (fms_sim_pending(sim, robots, 64, &n) != FMS_OK) FAIL("fms_sim_pending");
        if (epoch % 2 == 0) {
            for (k = 0; k < n; k++) {
                uint32_t a = 0;
                if (fms_sim_action_mask(sim, robots[k], mask, info.n_actions) != FMS_OK)
                    FAIL("fms_sim_action_mask");
                while (!mask[a]) a++;
                if (fms_sim_act(sim, robots[k], a) != FMS_OK) FAIL("fms_sim_act");
            }
        } else {
            uint32_t r;
            for (r = 0; r < info.n_robots; r++) acts[r] = (uint32_t)info.n_actions - 1;
            if (n > 0) {
                uint32_t a = 0;
                if (fms_sim_action_mask(sim, robots[0], mask, info.n_actions) != FMS_OK)
                    FAIL("fms_sim_action_mask");
                while (!mask[a]) a++;
                acts[robots[0]] = a;
            }
            if (fms_sim_act_epoch(sim, acts, info.n_robots) != FMS_OK) FAIL("fms_sim_act_epoch");
        }
        if (fms_sim_advance(sim, &step) != FMS_OK) FAIL("fms_sim_advance");
        epoch++;
    }
    printf("events %lu\nsilent %lu\nsmall %lu\nepochs %lu\n", c.events, silent,
           c.small_struct, epoch);
    fms_sim_free(sim);
    fms_line_free(line);
    return 0;
}
