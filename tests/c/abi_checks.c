/*
 * abi_checks.c: negative and concurrency checks of the C ABI, run by
 * tests/c_abi.rs (also under valgrind).
 *
 *   abi_checks LINE.yaml POLICY.safetensors
 *
 * Every failing call must return the right status, leave its out-parameter
 * untouched and set a message; 4 threads deciding at once must answer as
 * one does. Prints "abi_checks: N checks, 0 failed" and exits 0 on success.
 */
#include "fmsched.h"

#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static int n_checks = 0, n_failed = 0;

static void check_at(int ok, const char *what, int line) {
    n_checks++;
    if (!ok) {
        n_failed++;
        fprintf(stderr, "abi_checks.c:%d: FAILED: %s (last error: \"%s\")\n", line, what,
                fms_last_error());
    }
}
#define CHECK(cond) check_at((cond) ? 1 : 0, #cond, __LINE__)

/* The call returns `want`, and the last error is set and contains `needle`. */
static void expect_at(FmsStatus got, FmsStatus want, const char *needle, const char *what,
                      int line) {
    char buf[512];
    const char *msg = fms_last_error();
    n_checks++;
    if (got != want || msg[0] == '\0' || (needle && !strstr(msg, needle))) {
        n_failed++;
        snprintf(buf, sizeof buf, "%s: got %s, want %s, message must contain \"%s\"", what,
                 fms_status_name((int32_t)got), fms_status_name((int32_t)want),
                 needle ? needle : "");
        fprintf(stderr, "abi_checks.c:%d: FAILED: %s (last error: \"%s\")\n", line, buf, msg);
    }
}
#define EXPECT(call, want, needle) expect_at((call), (want), (needle), #call, __LINE__)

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
    *len = (size_t)n;
    return buf;
}

/* A recorded decision event: copies of a plant state and the robot asked. */
typedef struct Event {
    FmsMachineState machines[16];
    uint32_t buffer_parts[64], buffer_free[16], robot_machine[8], robot_dest[8];
    uint8_t robot_busy[8];
    double demand[8], produced[8], robot_free_at[8];
    FmsPlantState state;
    uint32_t robot;
    uint32_t action; /* single-thread answer */
} Event;

#define MAX_EVENTS 400
static Event events[MAX_EVENTS];
static size_t n_events = 0;

static void record(const FmsPlantState *p, uint32_t robot) {
    Event *e = &events[n_events++];
    memcpy(e->machines, p->machines, p->n_machines * sizeof *p->machines);
    memcpy(e->buffer_parts, p->buffer_parts, p->n_buffer_parts * sizeof *p->buffer_parts);
    memcpy(e->buffer_free, p->buffer_free, p->n_buffers * sizeof *p->buffer_free);
    memcpy(e->robot_machine, p->robot_machine, p->n_robots * sizeof *p->robot_machine);
    memcpy(e->robot_busy, p->robot_busy, p->n_robots * sizeof *p->robot_busy);
    memcpy(e->demand, p->demand, p->n_products * sizeof *p->demand);
    memcpy(e->produced, p->produced, p->n_products * sizeof *p->produced);
    memcpy(e->robot_dest, p->robot_dest, p->n_robots * sizeof *p->robot_dest);
    memcpy(e->robot_free_at, p->robot_free_at, p->n_robots * sizeof *p->robot_free_at);
    e->state = *p;
    /* A trained policy reads neither; they point into the sim. */
    e->state.machine_ready_s = NULL;
    e->state.released = NULL;
    e->state.robot_dest = e->robot_dest;
    e->state.robot_free_at = e->robot_free_at;
    e->state.machines = e->machines;
    e->state.buffer_parts = e->buffer_parts;
    e->state.buffer_free = e->buffer_free;
    e->state.robot_machine = e->robot_machine;
    e->state.robot_busy = e->robot_busy;
    e->state.demand = e->demand;
    e->state.produced = e->produced;
    e->robot = robot;
}

typedef struct Worker {
    const FmsPolicy *policy;
    const FmsLine *line;
    size_t mismatches, errors;
} Worker;

static void *worker(void *arg) {
    Worker *w = arg;
    int rep;
    size_t i;
    for (rep = 0; rep < 5; rep++) {
        for (i = 0; i < n_events; i++) {
            FmsAssignment a;
            if (fms_policy_decide_state(w->policy, w->line, &events[i].state, events[i].robot,
                                        &a) != FMS_OK) {
                w->errors++;
            } else if (a.action != events[i].action) {
                w->mismatches++;
            }
        }
    }
    /* This thread's failure must not show in another thread's last error. */
    fms_line_info(NULL, NULL);
    return NULL;
}

/* A tiny xorshift for the state fuzz. */
static uint64_t rng_state = 0x9e3779b97f4a7c15ull;
static uint32_t rnd(uint32_t n) {
    rng_state ^= rng_state << 13;
    rng_state ^= rng_state >> 7;
    rng_state ^= rng_state << 17;
    return (uint32_t)(rng_state % n);
}

int main(int argc, char **argv) {
    FmsLine *line = NULL, *other = NULL;
    FmsPolicy *policy = NULL;
    FmsSim *sim = NULL;
    FmsLineInfo info;
    FmsPolicyInfo pinfo;
    static int dummy;
    FmsLine *const line_sentinel = (FmsLine *)(void *)&dummy;
    FmsPolicy *const policy_sentinel = (FmsPolicy *)(void *)&dummy;
    FmsSim *const sim_sentinel = (FmsSim *)(void *)&dummy;
    char *yaml = NULL;
    uint8_t *policy_bytes = NULL;
    size_t yaml_len = 0, policy_len = 0;

    if (argc < 3) {
        fprintf(stderr, "usage: abi_checks LINE.yaml POLICY.safetensors\n");
        return 2;
    }
    yaml = read_file(argv[1], &yaml_len);
    policy_bytes = read_file(argv[2], &policy_len);
    if (!yaml || !policy_bytes) {
        fprintf(stderr, "abi_checks: cannot read %s or %s\n", argv[1], argv[2]);
        return 2;
    }

    info.struct_size = sizeof info;
    pinfo.struct_size = sizeof pinfo;
    /* ---- version, last error, status names ---- */
    CHECK(strlen(fms_version()) > 0);
    CHECK(fms_abi_version() == FMS_ABI_VERSION);
    CHECK(strcmp(fms_last_error(), "") == 0);
    CHECK(strcmp(fms_status_name(FMS_BUFFER_TOO_SMALL), "FMS_BUFFER_TOO_SMALL") == 0);
    CHECK(strcmp(fms_status_name(-1), "FMS_UNKNOWN_STATUS") == 0);
    CHECK(FMS_OK == 0 && FMS_NULL_ARGUMENT == 1 && FMS_INVALID_ARGUMENT == 2 &&
          FMS_CONFIG_ERROR == 3 && FMS_IO_ERROR == 4 && FMS_POLICY_ERROR == 5 &&
          FMS_INFEASIBLE_ACTION == 6 && FMS_BUFFER_TOO_SMALL == 7 && FMS_CANCELLED == 8 &&
          FMS_UNSUPPORTED == 9 && FMS_PANIC == 10 && FMS_TRAIN_ERROR == 11 &&
          FMS_INTERNAL_ERROR == 12 && FMS_EVENT_BUDGET == 13);
    CHECK(strcmp(fms_status_name(FMS_EVENT_BUDGET), "FMS_EVENT_BUDGET") == 0);

    /* ---- lines ---- */
    {
        FmsLine *out = line_sentinel;
        const char *bad_syntax = "name: broken\nhorizon_h: 8\nmachines: [\n  {name: S1,\n";
        const char *bad_utf8 = "name: \xff\xfe\n";
        EXPECT(fms_line_from_yaml(NULL, 10, &out), FMS_NULL_ARGUMENT, "yaml");
        CHECK(out == line_sentinel);
        EXPECT(fms_line_from_yaml(yaml, yaml_len, NULL), FMS_NULL_ARGUMENT, "out");
        EXPECT(fms_line_from_yaml(bad_syntax, strlen(bad_syntax), &out), FMS_CONFIG_ERROR,
               "line ");
        CHECK(out == line_sentinel);
        EXPECT(fms_line_from_yaml(bad_utf8, strlen(bad_utf8), &out), FMS_INVALID_ARGUMENT,
               "UTF-8");
        CHECK(out == line_sentinel);
        EXPECT(fms_line_from_yaml(yaml, (size_t)1 << 40, &out), FMS_CONFIG_ERROR, "limit");
        CHECK(out == line_sentinel);
        EXPECT(fms_line_from_file(NULL, &out), FMS_NULL_ARGUMENT, "path");
        EXPECT(fms_line_from_file("/nonexistent/line.yaml", &out), FMS_IO_ERROR,
               "/nonexistent/line.yaml");
        CHECK(out == line_sentinel);
        EXPECT(fms_line_info(NULL, &info), FMS_NULL_ARGUMENT, "line");
        CHECK(fms_line_name(NULL) == NULL);
    }
    {
        /* A semantically invalid line: the message names the field. */
        const char *bad =
            "name: bad\nhorizon_h: 8\ntravel_s: 5\nrobots: {count: 1}\n"
            "machines:\n"
            "  - {name: S1, processing_s: 60, load_s: 15, unload_s: 10, mtbf_min: -3, mttr_min: "
            "5}\n"
            "  - {name: S2, processing_s: 60, load_s: 15, unload_s: 10}\n"
            "buffers:\n  - {capacity: 5}\n"
            "products:\n  - {name: P1, route: [S1, S2]}\n"
            "demand: {process: poisson, rate_per_h: 10, mix: [1]}\n"
            "reward: {ppl: 1.0, delay: [1], surfeit: [0]}\n";
        FmsLine *out = line_sentinel;
        EXPECT(fms_line_from_yaml(bad, strlen(bad), &out), FMS_CONFIG_ERROR, "mtbf");
        CHECK(out == line_sentinel);
    }
    CHECK(fms_line_from_yaml(yaml, yaml_len, &line) == FMS_OK);
    if (!line) goto end;
    {
        /* Growable structs: a struct_size the library cannot trust is
         * refused and the struct left as it was. */
        FmsLineInfo small;
        memset(&small, 0x5a, sizeof small);
        small.struct_size = 3;
        EXPECT(fms_line_info(line, &small), FMS_INVALID_ARGUMENT, "struct_size");
        CHECK(small.struct_size == 3 && small.n_machines == (size_t)0x5a5a5a5a5a5a5a5aull);
        small.struct_size = FMS_MAX_STRUCT_SIZE + 1;
        EXPECT(fms_line_info(line, &small), FMS_INVALID_ARGUMENT, "struct_size");
    }
    CHECK(fms_line_info(line, &info) == FMS_OK);
    CHECK(info.struct_size == sizeof info);
    CHECK(info.n_actions == info.n_machines * (info.n_products + 1) + 1);
    CHECK(info.n_buffer_parts == info.n_buffers * info.n_products);
    EXPECT(fms_line_info(line, NULL), FMS_NULL_ARGUMENT, "out");
    if (info.n_machines > 16 || info.n_buffer_parts > 64 || info.n_robots > 8 ||
        info.n_products > 8) {
        fprintf(stderr, "abi_checks: the line is larger than this program's fixed arrays\n");
        return 2;
    }

    /* ---- policies ---- */
    {
        FmsPolicy *out = policy_sentinel;
        EXPECT(fms_policy_load(NULL, &out), FMS_NULL_ARGUMENT, "path");
        EXPECT(fms_policy_load("/nonexistent/policy.safetensors", &out), FMS_IO_ERROR,
               "/nonexistent/policy.safetensors");
        CHECK(out == policy_sentinel);
        EXPECT(fms_policy_load_bytes(NULL, 10, &out), FMS_NULL_ARGUMENT, "bytes");
        EXPECT(fms_policy_load_bytes(policy_bytes, policy_len / 2, &out), FMS_POLICY_ERROR,
               "<bytes>");
        CHECK(out == policy_sentinel);
        EXPECT(fms_policy_load_bytes(policy_bytes, 7, &out), FMS_POLICY_ERROR, NULL);
        CHECK(out == policy_sentinel);
        EXPECT(fms_policy_load_bytes(policy_bytes, 0, &out), FMS_POLICY_ERROR, NULL);
        CHECK(out == policy_sentinel);
        EXPECT(fms_policy_load_bytes(policy_bytes, policy_len - 1, &out), FMS_POLICY_ERROR,
               NULL);
        CHECK(out == policy_sentinel);
    }
    CHECK(fms_policy_load_bytes(policy_bytes, policy_len, &policy) == FMS_OK);
    if (!policy) goto end;
    CHECK(fms_policy_check_line(policy, line) == FMS_OK);
    CHECK(fms_policy_info(policy, &pinfo) == FMS_OK);
    CHECK(pinfo.n_actions == info.n_actions && pinfo.n_robots == info.n_robots);
    EXPECT(fms_policy_check_line(NULL, line), FMS_NULL_ARGUMENT, "policy");
    EXPECT(fms_policy_check_line(policy, NULL), FMS_NULL_ARGUMENT, "line");
    {
        /* A line of another shape: the policy does not fit it. */
        const char *small =
            "name: small\nhorizon_h: 1\ntravel_s: 5\nrobots: {count: 1}\n"
            "machines:\n"
            "  - {name: S1, processing_s: 60, load_s: 15, unload_s: 10}\n"
            "  - {name: S2, processing_s: 60, load_s: 15, unload_s: 10}\n"
            "buffers:\n  - {capacity: 5}\n"
            "products:\n  - {name: P1, route: [S1, S2]}\n"
            "demand: {process: poisson, rate_per_h: 10, mix: [1]}\n"
            "reward: {ppl: 1.0, delay: [1], surfeit: [0]}\n";
        CHECK(fms_line_from_yaml(small, strlen(small), &other) == FMS_OK);
        EXPECT(fms_policy_check_line(policy, other), FMS_POLICY_ERROR, "n_machines");
    }

    /* ---- sims ---- */
    {
        FmsSim *out = sim_sentinel;
        EXPECT(fms_sim_new(NULL, 1, &out), FMS_NULL_ARGUMENT, "line");
        CHECK(out == sim_sentinel);
        EXPECT(fms_sim_new(line, 1, NULL), FMS_NULL_ARGUMENT, "out");
    }
    CHECK(fms_sim_new(line, 3, &sim) == FMS_OK);
    if (!sim) goto end;
    {
        uint32_t robots[8] = {77, 77, 77, 77, 77, 77, 77, 77};
        size_t n = 12345;
        float obs[512];
        uint8_t mask[256];
        char json[16];
        size_t needed = 0;
        uint32_t action = 4242;
        FmsStep step = {-1.0, -1.0, 9};
        FmsAssignment joint[8];
        FmsPlantState ps;
        size_t a;
        uint32_t r0;
        CHECK(info.obs_len <= 512 && info.n_actions <= 256);

        EXPECT(fms_sim_pending(NULL, robots, 8, &n), FMS_NULL_ARGUMENT, "sim");
        EXPECT(fms_sim_pending(sim, robots, 8, NULL), FMS_NULL_ARGUMENT, "n");
        CHECK(fms_sim_pending(sim, robots, 8, &n) == FMS_OK && n > 0);
        r0 = robots[0];
        robots[0] = 77;
        n = 12345;
        EXPECT(fms_sim_pending(sim, robots, 0, &n), FMS_BUFFER_TOO_SMALL, "capacity");
        CHECK(n > 0 && n <= info.n_robots && robots[0] == 77);
        EXPECT(fms_sim_pending(sim, NULL, 8, &n), FMS_NULL_ARGUMENT, "robots");

        EXPECT(fms_sim_observe(sim, (uint32_t)info.n_robots, obs, info.obs_len),
               FMS_INVALID_ARGUMENT, "robot");
        EXPECT(fms_sim_observe(sim, r0, obs, info.obs_len - 1), FMS_INVALID_ARGUMENT, "len");
        EXPECT(fms_sim_observe(sim, r0, NULL, info.obs_len), FMS_NULL_ARGUMENT, "obs");
        EXPECT(fms_sim_observe_layout(sim, r0, 7, obs, info.obs_len), FMS_INVALID_ARGUMENT,
               "layout");
        CHECK(fms_sim_observe_layout(sim, r0, FMS_OBS_PAPER, obs, info.paper_obs_len) == FMS_OK);
        EXPECT(fms_sim_action_mask(sim, 99, mask, info.n_actions), FMS_INVALID_ARGUMENT, "robot");
        EXPECT(fms_sim_action_mask(sim, r0, mask, info.n_actions + 1), FMS_INVALID_ARGUMENT,
               "len");
        CHECK(fms_sim_action_mask(sim, r0, mask, info.n_actions) == FMS_OK);
        CHECK(mask[info.n_actions - 1] == 1);

        EXPECT(fms_sim_act(sim, 99, 0), FMS_INVALID_ARGUMENT, "robot");
        EXPECT(fms_sim_act(sim, r0, (uint32_t)info.n_actions), FMS_INVALID_ARGUMENT, "action");
        EXPECT(fms_sim_act(NULL, r0, 0), FMS_NULL_ARGUMENT, "sim");
        for (a = 0; a + 1 < info.n_actions && mask[a]; a++) {
        }
        CHECK(a + 1 < info.n_actions); /* some action is masked out */
        EXPECT(fms_sim_act(sim, r0, (uint32_t)a), FMS_INFEASIBLE_ACTION, "infeasible");
        {
            /* Nothing changed: the robot is still pending with the same mask. */
            uint8_t again[256];
            CHECK(fms_sim_action_mask(sim, r0, again, info.n_actions) == FMS_OK);
            CHECK(memcmp(mask, again, info.n_actions) == 0);
        }

        memset(json, 'x', sizeof json);
        EXPECT(fms_sim_metrics_json(sim, json, sizeof json, &needed), FMS_BUFFER_TOO_SMALL,
               "capacity");
        CHECK(needed > sizeof json && json[0] == 'x' && json[sizeof json - 1] == 'x');
        EXPECT(fms_sim_metrics_json(sim, json, sizeof json, NULL), FMS_NULL_ARGUMENT, "needed");
        {
            char *big = malloc(needed);
            size_t got = 0;
            CHECK(big && fms_sim_metrics_json(sim, big, needed, &got) == FMS_OK);
            CHECK(big && got == needed && strlen(big) + 1 == needed && big[0] == '{');
            CHECK(big && strstr(big, "\"line\":\"paper-case-study\"") != NULL);
            free(big);
        }
        EXPECT(fms_sim_advance(sim, NULL), FMS_NULL_ARGUMENT, "out");
        EXPECT(fms_sim_plant_state(sim, NULL), FMS_NULL_ARGUMENT, "out");
        EXPECT(fms_sim_reset(NULL, 1), FMS_NULL_ARGUMENT, "sim");

        /* Policy decisions: bad arguments leave the out-parameter alone. */
        CHECK(fms_sim_observe(sim, r0, obs, info.obs_len) == FMS_OK);
        EXPECT(fms_policy_decide(policy, r0, obs, pinfo.input_len + 1, mask, info.n_actions,
                                 &action),
               FMS_INVALID_ARGUMENT, "obs_len");
        EXPECT(fms_policy_decide(policy, r0, obs, pinfo.input_len, mask, info.n_actions - 1,
                                 &action),
               FMS_INVALID_ARGUMENT, "mask_len");
        EXPECT(fms_policy_decide(policy, 99, obs, pinfo.input_len, mask, info.n_actions,
                                 &action),
               FMS_INVALID_ARGUMENT, "robot");
        EXPECT(fms_policy_decide(policy, r0, NULL, pinfo.input_len, mask, info.n_actions,
                                 &action),
               FMS_NULL_ARGUMENT, "obs");
        {
            uint8_t bad_mask[256];
            memcpy(bad_mask, mask, info.n_actions);
            bad_mask[0] = 2;
            EXPECT(fms_policy_decide(policy, r0, obs, pinfo.input_len, bad_mask, info.n_actions,
                                     &action),
                   FMS_INVALID_ARGUMENT, "mask[0]");
        }
        CHECK(action == 4242);
        EXPECT(fms_policy_decide_sim(policy, sim, 99, &action), FMS_INVALID_ARGUMENT, "robot");
        EXPECT(fms_policy_decide_sim(policy, NULL, r0, &action), FMS_NULL_ARGUMENT, "sim");
        CHECK(action == 4242);
        if (pinfo.actor == 0 && pinfo.obs_layout == FMS_OBS_EXTENDED) {
            /* A per-robot actor's input is the observation itself. */
            uint32_t via_obs = 1, via_sim = 2;
            CHECK(fms_policy_decide(policy, r0, obs, pinfo.input_len, mask, info.n_actions,
                                    &via_obs) == FMS_OK);
            CHECK(fms_policy_decide_sim(policy, sim, r0, &via_sim) == FMS_OK);
            CHECK(via_obs == via_sim);
        }

        /* Plant states: counts, pointers and values are checked. */
        EXPECT(fms_plant_state_init(NULL, sizeof ps), FMS_NULL_ARGUMENT, "state");
        EXPECT(fms_plant_state_init(&ps, 8), FMS_INVALID_ARGUMENT, "struct_size");
        CHECK(FMS_PLANT_STATE_INIT(&ps) == FMS_OK);
        CHECK(ps.struct_size == sizeof ps && ps.machines == NULL && ps.released == NULL);
        CHECK(fms_sim_plant_state(sim, &ps) == FMS_OK);
        CHECK(ps.machine_ready_s != NULL && ps.released != NULL);
        {
            /* A struct from a newer header: accepted while the fields this
             * library does not know are 0, refused once one is set. */
            struct {
                FmsPlantState s;
                double newer_field;
            } newer;
            FmsAssignment out = {4242, 42, 42};
            memset(&newer, 0, sizeof newer);
            newer.s = ps;
            newer.s.struct_size = sizeof newer;
            CHECK(fms_policy_decide_state(policy, line, &newer.s, r0, &out) == FMS_OK);
            newer.newer_field = 1.0;
            out.action = 4242;
            EXPECT(fms_policy_decide_state(policy, line, &newer.s, r0, &out), FMS_UNSUPPORTED,
                   "newer header");
            CHECK(out.action == 4242);
            newer.s.struct_size = 0;
            EXPECT(fms_policy_decide_state(policy, line, &newer.s, r0, &out),
                   FMS_INVALID_ARGUMENT, "struct_size");
        }
        {
            FmsAssignment out = {4242, 42, 42};
            FmsPlantState bad = ps;
            FmsMachineState ms[16];
            uint32_t rm[8];
            bad.n_machines = ps.n_machines + 1;
            EXPECT(fms_policy_decide_state(policy, line, &bad, r0, &out), FMS_INVALID_ARGUMENT,
                   "n_machines");
            bad = ps;
            bad.n_buffer_parts = 0;
            EXPECT(fms_policy_decide_state(policy, line, &bad, r0, &out), FMS_INVALID_ARGUMENT,
                   "n_buffer_parts");
            bad = ps;
            bad.machines = NULL;
            EXPECT(fms_policy_decide_state(policy, line, &bad, r0, &out), FMS_NULL_ARGUMENT,
                   "machines");
            bad = ps;
            memcpy(ms, ps.machines, ps.n_machines * sizeof *ms);
            ms[1].product = 99;
            bad.machines = ms;
            EXPECT(fms_policy_decide_state(policy, line, &bad, r0, &out), FMS_INVALID_ARGUMENT,
                   "product");
            ms[1] = ps.machines[1];
            ms[1].up = 2;
            EXPECT(fms_policy_decide_state(policy, line, &bad, r0, &out), FMS_INVALID_ARGUMENT,
                   "machines[1]");
            bad = ps;
            memcpy(rm, ps.robot_machine, ps.n_robots * sizeof *rm);
            rm[0] = (uint32_t)info.n_machines;
            bad.robot_machine = rm;
            EXPECT(fms_policy_decide_state(policy, line, &bad, r0, &out), FMS_INVALID_ARGUMENT,
                   "robot_machine[0]");
            bad = ps;
            bad.time_s = -1.0;
            EXPECT(fms_policy_decide_state(policy, line, &bad, r0, &out), FMS_INVALID_ARGUMENT,
                   "time_s");
            EXPECT(fms_policy_decide_state(policy, line, &ps, 99, &out), FMS_INVALID_ARGUMENT,
                   "robot");
            EXPECT(fms_policy_decide_state(policy, line, NULL, r0, &out), FMS_NULL_ARGUMENT,
                   "state");
            EXPECT(fms_policy_decide_state(policy, other, &ps, 0, &out), FMS_INVALID_ARGUMENT,
                   "n_machines");
            CHECK(out.action == 4242 && out.machine == 42 && out.product == 42);
        }

        /* Run the shift, recording decision events; decide_state agrees with
         * decide_sim at every one. */
        for (;;) {
            size_t k;
            uint8_t done = 0;
            CHECK(fms_sim_done(sim, &done) == FMS_OK);
            if (done) break;
            CHECK(fms_sim_pending(sim, robots, 8, &n) == FMS_OK);
            /* The joint answer for the epoch, before any robot acts: the
             * per-robot answers below, each on the state the earlier ones
             * left, must be the same. */
            CHECK(FMS_PLANT_STATE_INIT(&ps) == FMS_OK && fms_sim_plant_state(sim, &ps) == FMS_OK);
            if (fms_policy_decide_epoch(policy, line, &ps, joint, info.n_robots) != FMS_OK) {
                CHECK(!"the joint decision failed");
                goto end;
            }
            for (k = 0; k < n; k++) {
                FmsAssignment as;
                uint32_t via_sim = 0;
                CHECK(FMS_PLANT_STATE_INIT(&ps) == FMS_OK &&
                      fms_sim_plant_state(sim, &ps) == FMS_OK);
                if (fms_policy_decide_state(policy, line, &ps, robots[k], &as) != FMS_OK ||
                    fms_policy_decide_sim(policy, sim, robots[k], &via_sim) != FMS_OK) {
                    CHECK(!"a decision failed");
                    goto end;
                }
                if (as.action != via_sim) CHECK(as.action == via_sim);
                if (as.action != joint[robots[k]].action) CHECK(as.action == joint[robots[k]].action);
                if (n_events < MAX_EVENTS) {
                    record(&ps, robots[k]);
                    events[n_events - 1].action = as.action;
                }
                if (fms_sim_act(sim, robots[k], as.action) != FMS_OK) {
                    CHECK(!"a decided action was infeasible");
                    goto end;
                }
            }
            CHECK(fms_sim_advance(sim, &step) == FMS_OK);
        }
        CHECK(step.done == 1);
        CHECK(fms_sim_pending(sim, robots, 8, &n) == FMS_OK && n == 0);
        EXPECT(fms_sim_act(sim, 0, (uint32_t)info.n_actions - 1), FMS_INFEASIBLE_ACTION, "ended");
        CHECK(n_events == MAX_EVENTS);
    }

    /* ---- 4 threads deciding at once answer as one ---- */
    {
        pthread_t th[4];
        Worker w[4];
        int t;
        const char *before;
        EXPECT(fms_sim_reset(NULL, 0), FMS_NULL_ARGUMENT, "fms_sim_reset");
        before = fms_last_error();
        for (t = 0; t < 4; t++) {
            w[t].policy = policy;
            w[t].line = line;
            w[t].mismatches = 0;
            w[t].errors = 0;
            CHECK(pthread_create(&th[t], NULL, worker, &w[t]) == 0);
        }
        for (t = 0; t < 4; t++) {
            CHECK(pthread_join(th[t], NULL) == 0);
            CHECK(w[t].errors == 0);
            CHECK(w[t].mismatches == 0);
        }
        CHECK(strstr(before, "fms_sim_reset") != NULL);
        CHECK(strstr(fms_last_error(), "fms_sim_reset") != NULL);
    }

    /* ---- fuzzed plant states: never an infeasible answer, never a panic ---- */
    {
        int i, ok = 0, invalid = 0, other_status = 0;
        FmsMachineState ms[16];
        uint32_t parts[64], freeb[16], rm[8], dest[8];
        uint8_t busy[8];
        double dem[8], prod[8], free_at[8];
        FmsPlantState s;
        CHECK(FMS_PLANT_STATE_INIT(&s) == FMS_OK);
        for (i = 0; i < 6000; i++) {
            size_t j;
            FmsAssignment a;
            FmsStatus st;
            for (j = 0; j < info.n_machines; j++) {
                ms[j].up = (uint8_t)(rnd(10) < 8);
                ms[j].assigned = (uint8_t)(rnd(3) == 0);
                ms[j].product = (int32_t)rnd((uint32_t)info.n_products + 1) - 1;
                ms[j].finished = (uint8_t)(ms[j].product >= 0 && rnd(2));
                if (rnd(50) == 0) ms[j].up = 3; /* an invalid value now and then */
            }
            for (j = 0; j < info.n_buffer_parts; j++) parts[j] = rnd(4);
            for (j = 0; j < info.n_buffers; j++) freeb[j] = rnd(6);
            for (j = 0; j < info.n_robots; j++) {
                rm[j] = rnd((uint32_t)info.n_machines);
                busy[j] = (uint8_t)rnd(2);
                /* An invalid destination now and then. */
                dest[j] = rnd((uint32_t)info.n_machines + (rnd(50) == 0));
                free_at[j] = rnd(28800);
            }
            for (j = 0; j < info.n_products; j++) {
                dem[j] = rnd(100);
                prod[j] = rnd(100);
            }
            s.time_s = rnd(28800);
            s.machines = ms;
            s.n_machines = info.n_machines;
            s.buffer_parts = parts;
            s.n_buffer_parts = info.n_buffer_parts;
            s.buffer_free = freeb;
            s.n_buffers = info.n_buffers;
            s.robot_machine = rm;
            s.robot_busy = busy;
            s.n_robots = info.n_robots;
            s.demand = dem;
            s.produced = prod;
            /* The optional arrays: reported, or not (NULL). */
            s.robot_dest = rnd(2) ? dest : NULL;
            s.robot_free_at = rnd(2) ? free_at : NULL;
            s.n_products = info.n_products;
            st = fms_policy_decide_state(policy, line, &s, rnd((uint32_t)info.n_robots), &a);
            if (st == FMS_OK) {
                ok++;
                if (a.action + 1 != info.n_actions) {
                    /* A task: the machine is ready in this state. */
                    const FmsMachineState *m = &ms[a.machine];
                    if (!(m->up == 1 && m->assigned == 0 && (m->product < 0 || m->finished)))
                        CHECK(!"an assignment on a machine that is not ready");
                }
            } else if (st == FMS_INVALID_ARGUMENT) {
                invalid++;
            } else {
                other_status++;
            }
        }
        CHECK(other_status == 0);
        CHECK(ok > 100 && invalid > 10);
    }

    /* ---- training ---- */
    {
        FmsTrainOptions o;
        EXPECT(fms_train_options_default(&o, 4), FMS_INVALID_ARGUMENT, "struct_size");
        CHECK(FMS_TRAIN_OPTIONS_DEFAULT(&o) == FMS_OK);
        CHECK(o.struct_size == sizeof o);
        CHECK(o.episodes > 0 && strcmp(o.algo, "modified-maddpg") == 0);
        EXPECT(fms_train(NULL, &o, NULL, NULL, "/tmp"), FMS_NULL_ARGUMENT, "line");
        EXPECT(fms_train(line, NULL, NULL, NULL, "/tmp"), FMS_NULL_ARGUMENT, "options");
        EXPECT(fms_train(line, &o, NULL, NULL, NULL), FMS_NULL_ARGUMENT, "out_dir");
        if (fms_has_training()) {
            o.algo = "no-such-algo";
            EXPECT(fms_train(line, &o, NULL, NULL, "/tmp"), FMS_INVALID_ARGUMENT, "algo");
            o.algo = NULL;
            o.episodes = 0;
            EXPECT(fms_train(line, &o, NULL, NULL, "/tmp"), FMS_INVALID_ARGUMENT, "episodes");
            o.episodes = 1;
            o.obs_layout = 5;
            EXPECT(fms_train(line, &o, NULL, NULL, "/tmp"), FMS_INVALID_ARGUMENT, "obs_layout");
        } else {
            EXPECT(fms_train(line, &o, NULL, NULL, "/tmp"), FMS_UNSUPPORTED, "train");
        }
    }

    /* ---- rules and the planner as policies ---- */
    {
        FmsPolicy *out = policy_sentinel, *rule = NULL, *planner = NULL;
        FmsPlantState ps, bad;
        FmsAssignment a = {4242, 42, 42}, joint[8];
        FmsPolicyInfo ri;
        uint32_t acts[8], robots[8], act = 4242;
        double ready[16], rel[8];
        size_t n = 0, r;
        int any_task = 0;
        EXPECT(fms_policy_rule(line, "no-such-rule", &out), FMS_INVALID_ARGUMENT, "no-such-rule");
        EXPECT(fms_policy_rule(line, "rollout:random", &out), FMS_INVALID_ARGUMENT, "random");
        EXPECT(fms_policy_rule(line, "rollout:fcfs-backlog:-5", &out), FMS_INVALID_ARGUMENT,
               "look-ahead");
        EXPECT(fms_policy_rule(line, "rollout:fcfs-backlog:600:2:nowait:1:x", &out),
               FMS_INVALID_ARGUMENT, "unexpected");
        EXPECT(fms_policy_rule(NULL, "nearest", &out), FMS_NULL_ARGUMENT, "line");
        EXPECT(fms_policy_rule(line, NULL, &out), FMS_NULL_ARGUMENT, "name");
        EXPECT(fms_policy_rule(line, "nearest", NULL), FMS_NULL_ARGUMENT, "out");
        EXPECT(fms_policy_rule(line, "\xff", &out), FMS_INVALID_ARGUMENT, "UTF-8");
        CHECK(out == policy_sentinel);
        CHECK(fms_policy_rule(line, "nearest-robot", &rule) == FMS_OK);
        CHECK(fms_policy_rule(line, "rollout:fcfs-backlog:300:2", &planner) == FMS_OK);
        if (!rule || !planner) goto rules_done;
        ri.struct_size = sizeof ri;
        CHECK(fms_policy_info(rule, &ri) == FMS_OK && ri.actor == 3 &&
              ri.n_robots == info.n_robots && ri.input_len == 0);
        CHECK(fms_policy_info(planner, &ri) == FMS_OK && ri.actor == 4);
        CHECK(fms_policy_check_line(rule, line) == FMS_OK);
        if (other) EXPECT(fms_policy_check_line(rule, other), FMS_POLICY_ERROR, "machines");
        EXPECT(fms_policy_reset(NULL, 5), FMS_NULL_ARGUMENT, "policy");
        CHECK(fms_policy_reset(rule, 5) == FMS_OK && fms_policy_reset(policy, 5) == FMS_OK);
        EXPECT(fms_policy_decide(rule, 0, NULL, 0, NULL, 0, &act), FMS_UNSUPPORTED, "trained");
        CHECK(act == 4242);
        CHECK(fms_sim_reset(sim, 3) == FMS_OK);
        CHECK(FMS_PLANT_STATE_INIT(&ps) == FMS_OK && fms_sim_plant_state(sim, &ps) == FMS_OK);
        CHECK(fms_sim_pending(sim, robots, 8, &n) == FMS_OK && n > 0);
        /* A rule needs the ready times and the released parts. */
        bad = ps;
        bad.machine_ready_s = NULL;
        bad.released = NULL;
        EXPECT(fms_policy_decide_state(rule, line, &bad, robots[0], &a), FMS_NULL_ARGUMENT,
               "machine_ready_s");
        CHECK(fms_policy_decide_state(policy, line, &bad, robots[0], &a) == FMS_OK);
        a.action = 4242;
        bad = ps;
        bad.released = NULL;
        EXPECT(fms_policy_decide_epoch(rule, line, &bad, joint, info.n_robots), FMS_NULL_ARGUMENT,
               "released");
        memcpy(ready, ps.machine_ready_s, info.n_machines * sizeof *ready);
        ready[0] = ps.time_s + 1.0;
        bad = ps;
        bad.machine_ready_s = ready;
        EXPECT(fms_policy_decide_state(rule, line, &bad, robots[0], &a), FMS_INVALID_ARGUMENT,
               "machine_ready_s[0]");
        memcpy(rel, ps.released, info.n_products * sizeof *rel);
        rel[0] = ps.produced[0] - 1.0;
        bad = ps;
        bad.released = rel;
        EXPECT(fms_policy_decide_state(rule, line, &bad, robots[0], &a), FMS_INVALID_ARGUMENT,
               "released[0]");
        CHECK(a.action == 4242);
        EXPECT(fms_policy_decide_state(planner, line, &ps, robots[0], &a), FMS_UNSUPPORTED,
               "fms_policy_decide_sim");
        EXPECT(fms_policy_decide_epoch(planner, line, &ps, joint, info.n_robots), FMS_UNSUPPORTED,
               "planner");
        CHECK(fms_policy_decide_state(rule, line, &ps, robots[0], &a) == FMS_OK);
        CHECK(a.action < info.n_actions);
        CHECK(fms_policy_decide_epoch(rule, line, &ps, joint, info.n_robots) == FMS_OK);
        for (r = 0; r < info.n_robots; r++) {
            acts[r] = joint[r].action;
            any_task |= joint[r].machine >= 0;
        }
        /* Joint assignments applied to a sim: all or nothing. */
        EXPECT(fms_sim_act_epoch(sim, acts, info.n_robots - 1), FMS_INVALID_ARGUMENT, "n");
        EXPECT(fms_sim_act_epoch(sim, NULL, info.n_robots), FMS_NULL_ARGUMENT, "actions");
        EXPECT(fms_sim_act_epoch(NULL, acts, info.n_robots), FMS_NULL_ARGUMENT, "sim");
        {
            uint32_t wrong[8];
            memcpy(wrong, acts, sizeof wrong);
            wrong[0] = (uint32_t)info.n_actions;
            EXPECT(fms_sim_act_epoch(sim, wrong, info.n_robots), FMS_INVALID_ARGUMENT,
                   "actions[0]");
        }
        CHECK(fms_sim_act_epoch(sim, acts, info.n_robots) == FMS_OK);
        if (any_task)
            EXPECT(fms_sim_act_epoch(sim, acts, info.n_robots), FMS_INFEASIBLE_ACTION,
                   "not waiting");
        {
            FmsStep step;
            CHECK(fms_sim_advance(sim, &step) == FMS_OK);
            CHECK(fms_sim_pending(sim, robots, 8, &n) == FMS_OK);
            if (n > 0) {
                CHECK(fms_policy_decide_sim(planner, sim, robots[0], &act) == FMS_OK);
                CHECK(act < info.n_actions);
                CHECK(fms_policy_decide_sim(rule, sim, robots[0], &act) == FMS_OK);
            }
        }
    rules_done:
        fms_policy_free(rule);
        fms_policy_free(planner);
    }

    /* ---- the event budget: an episode that spends it stops, and advance
       says so (FMS_EVENT_BUDGET, *out untouched) until a reset ---- */
    {
        FmsSim *b = NULL;
        FmsStep step, sentinel = {-1.0, -1.0, 7};
        FmsStatus st = FMS_OK;
        uint8_t done = 0;
        int advances = 0;
        EXPECT(fms_sim_set_event_budget(NULL, 10), FMS_NULL_ARGUMENT, "sim");
        CHECK(fms_sim_new(line, 5, &b) == FMS_OK);
        if (!b) goto end;
        CHECK(fms_sim_set_event_budget(b, 300) == FMS_OK);
        /* Every robot waits: each advance runs to the next epoch. */
        while (advances < 100000) {
            step = sentinel;
            st = fms_sim_advance(b, &step);
            advances++;
            if (st != FMS_OK || step.done) break;
        }
        CHECK(st == FMS_EVENT_BUDGET);
        CHECK(step.time_s == -1.0 && step.reward == -1.0 && step.done == 7);
        CHECK(strstr(fms_last_error(), "fms_sim_advance") != NULL);
        CHECK(strstr(fms_last_error(), "event budget of 300 events") != NULL);
        CHECK(strstr(fms_last_error(), "seed 5") != NULL);
        CHECK(fms_sim_done(b, &done) == FMS_OK && done == 1);
        step = sentinel;
        EXPECT(fms_sim_advance(b, &step), FMS_EVENT_BUDGET, "event budget");
        CHECK(step.done == 7);
        /* A reset starts a new episode under the same budget; 0 restores the
           default, under which the case study's shift ends normally. */
        CHECK(fms_sim_reset(b, 5) == FMS_OK);
        CHECK(fms_sim_set_event_budget(b, 0) == FMS_OK);
        for (advances = 0; advances < 100000; advances++) {
            st = fms_sim_advance(b, &step);
            if (st != FMS_OK || step.done) break;
        }
        CHECK(st == FMS_OK && step.done == 1);
        fms_sim_free(b);
    }

end:
    /* Free functions accept NULL. */
    fms_line_free(NULL);
    fms_sim_free(NULL);
    fms_policy_free(NULL);
    fms_sim_free(sim);
    fms_policy_free(policy);
    fms_line_free(other);
    fms_line_free(line);
    free(yaml);
    free(policy_bytes);
    printf("abi_checks: %d checks, %d failed\n", n_checks, n_failed);
    return n_failed == 0 ? 0 : 1;
}
