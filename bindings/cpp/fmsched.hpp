// fmsched.hpp: header-only C++17 wrapper of the fmsched C ABI (fmsched.h).
//
// Move-only RAII handles (Line, Sim, Policy) that free themselves, and
// errors as exceptions (fmsched::Error) that carry the FmsStatus and the
// library's message. Thread safety is the C ABI's: a Line and a Policy may be
// used from many threads at once; a Sim from one thread at a time.
//
// SPDX-License-Identifier: MIT OR Apache-2.0
#ifndef FMSCHED_HPP
#define FMSCHED_HPP

#include "fmsched.h"

#include <cstddef>
#include <cstdint>
#include <exception>
#include <functional>
#include <memory>
#include <stdexcept>
#include <string>
#include <string_view>
#include <vector>

namespace fmsched {

/// A failed call: the status and this thread's last error message.
class Error : public std::runtime_error {
  public:
    Error(FmsStatus status, const std::string &message)
        : std::runtime_error(message), status_(status) {}
    /// The status the C call returned.
    FmsStatus status() const noexcept { return status_; }
    /// Its name, e.g. "FMS_CONFIG_ERROR".
    const char *status_name() const noexcept {
        return fms_status_name(static_cast<int32_t>(status_));
    }

  private:
    FmsStatus status_;
};

namespace detail {
/// Throw fmsched::Error unless `status` is FMS_OK.
inline void check(FmsStatus status) {
    if (status != FMS_OK) {
        throw Error(status, std::string(fms_status_name(static_cast<int32_t>(status))) + ": " +
                                fms_last_error());
    }
}
struct LineDeleter {
    void operator()(FmsLine *p) const noexcept { fms_line_free(p); }
};
struct SimDeleter {
    void operator()(FmsSim *p) const noexcept { fms_sim_free(p); }
};
struct PolicyDeleter {
    void operator()(FmsPolicy *p) const noexcept { fms_policy_free(p); }
};
} // namespace detail

/// The library's version string.
inline std::string version() { return fms_version(); }

/// The C ABI version of the library loaded at run time (compare it with
/// FMS_ABI_VERSION, the header's).
inline std::uint32_t abi_version() noexcept { return fms_abi_version(); }

/// An FmsPlantState initialised for this header's layout: every field 0 or
/// NULL, struct_size set (fms_plant_state_init).
inline FmsPlantState plant_state_init() {
    FmsPlantState s;
    detail::check(fms_plant_state_init(&s, sizeof s));
    return s;
}

/// A validated, immutable line. Move-only; shareable between threads by
/// reference.
class Line {
  public:
    /// Read, parse and validate a line file.
    static Line from_file(const std::string &path) {
        FmsLine *p = nullptr;
        detail::check(fms_line_from_file(path.c_str(), &p));
        return Line(p);
    }
    /// Parse and validate a line from YAML text.
    static Line from_yaml(std::string_view yaml) {
        FmsLine *p = nullptr;
        detail::check(fms_line_from_yaml(yaml.data(), yaml.size(), &p));
        return Line(p);
    }
    /// The sizes of its decision interface.
    FmsLineInfo info() const {
        FmsLineInfo out{};
        out.struct_size = sizeof out;
        detail::check(fms_line_info(raw(), &out));
        return out;
    }
    /// Its name.
    std::string name() const { return fms_line_name(raw()); }
    /// The C handle (still owned by this object).
    const FmsLine *raw() const noexcept { return p_.get(); }

  private:
    explicit Line(FmsLine *p) : p_(p) {}
    std::unique_ptr<FmsLine, detail::LineDeleter> p_;
};

/// One episode of a line. Move-only; one thread at a time.
class Sim {
  public:
    /// A simulator of `line` for episode `seed`, at its first epoch. It keeps
    /// its own reference to the line.
    Sim(const Line &line, std::uint64_t seed) {
        FmsSim *p = nullptr;
        detail::check(fms_sim_new(line.raw(), seed, &p));
        p_.reset(p);
        info_.struct_size = sizeof info_;
        detail::check(fms_line_info(line.raw(), &info_));
    }
    /// Start a new episode with `seed`.
    void reset(std::uint64_t seed) { after(fms_sim_reset(raw(), seed)); }
    /// What set_trace takes: called with every event, in order.
    using TraceCallback = std::function<void(const FmsTraceEvent &event)>;
    /// Call `f` with every event from now on (fms_sim_set_trace), during the
    /// call that produces it; reset() afterwards to trace a whole episode.
    /// An empty function turns tracing off. An exception thrown by `f` stops
    /// the delivery of that call's remaining events and is rethrown from the
    /// call (reset, act, act_epoch or advance). `f` must not use this Sim.
    void set_trace(TraceCallback f) {
        if (!f) {
            detail::check(fms_sim_set_trace(raw(), nullptr, nullptr));
            trace_.reset();
            return;
        }
        auto ctx = std::make_unique<TraceCtx>();
        ctx->f = std::move(f);
        auto trampoline = [](void *user, const FmsTraceEvent *e) {
            auto *c = static_cast<TraceCtx *>(user);
            if (c->error) return;
            try {
                c->f(*e);
            } catch (...) {
                c->error = std::current_exception();
            }
        };
        detail::check(fms_sim_set_trace(raw(), +trampoline, ctx.get()));
        trace_ = std::move(ctx);
    }
    /// Let every episode handle at most `max_events` events (0: the
    /// default); advance() then throws Error with FMS_EVENT_BUDGET
    /// (fms_sim_set_event_budget).
    void set_event_budget(std::uint64_t max_events) {
        detail::check(fms_sim_set_event_budget(raw(), max_events));
    }
    /// The robots to decide at this epoch, in robot order.
    std::vector<std::uint32_t> pending() const {
        std::vector<std::uint32_t> out(info_.n_robots);
        std::size_t n = 0;
        detail::check(fms_sim_pending(raw(), out.data(), out.size(), &n));
        out.resize(n);
        return out;
    }
    /// Whether the shift has ended.
    bool done() const {
        std::uint8_t d = 0;
        detail::check(fms_sim_done(raw(), &d));
        return d != 0;
    }
    /// Seconds since the shift began.
    double time_s() const {
        double t = 0.0;
        detail::check(fms_sim_time(raw(), &t));
        return t;
    }
    /// `robot`'s observation in the extended layout.
    std::vector<float> observe(std::uint32_t robot) const {
        std::vector<float> out(info_.obs_len);
        detail::check(fms_sim_observe(raw(), robot, out.data(), out.size()));
        return out;
    }
    /// `robot`'s action mask (1 feasible, 0 not; the last entry is wait).
    std::vector<std::uint8_t> action_mask(std::uint32_t robot) const {
        std::vector<std::uint8_t> out(info_.n_actions);
        detail::check(fms_sim_action_mask(raw(), robot, out.data(), out.size()));
        return out;
    }
    /// Apply `action` for the pending `robot` (throws on an infeasible one).
    void act(std::uint32_t robot, std::uint32_t action) {
        after(fms_sim_act(raw(), robot, action));
    }
    /// Apply a joint assignment (one action per robot, e.g. from
    /// Policy::decide_epoch on plant_state()) in an order in which each task
    /// is feasible; all or nothing (fms_sim_act_epoch).
    void act_epoch(const std::vector<std::uint32_t> &actions) {
        after(fms_sim_act_epoch(raw(), actions.data(), actions.size()));
    }
    /// The same from assignments.
    void act_epoch(const std::vector<FmsAssignment> &joint) {
        std::vector<std::uint32_t> actions;
        actions.reserve(joint.size());
        for (const FmsAssignment &a : joint) actions.push_back(a.action);
        act_epoch(actions);
    }
    /// Run to the next epoch or the end of the shift.
    FmsStep advance() {
        FmsStep s{};
        after(fms_sim_advance(raw(), &s));
        return s;
    }
    /// The sim's plant state; its pointers are valid until the sim changes.
    FmsPlantState plant_state() const {
        FmsPlantState s = plant_state_init();
        detail::check(fms_sim_plant_state(raw(), &s));
        return s;
    }
    /// The episode's metrics as JSON (see fms_sim_metrics_json).
    std::string metrics_json() const {
        std::size_t needed = 0;
        FmsStatus st = fms_sim_metrics_json(raw(), nullptr, 0, &needed);
        if (st != FMS_BUFFER_TOO_SMALL) detail::check(st);
        std::string out(needed, '\0');
        detail::check(fms_sim_metrics_json(raw(), out.data(), out.size(), &needed));
        out.resize(needed - 1); // drop the NUL
        return out;
    }
    /// The line's sizes.
    const FmsLineInfo &info() const noexcept { return info_; }
    /// The C handle (still owned by this object).
    const FmsSim *raw() const noexcept { return p_.get(); }
    FmsSim *raw() noexcept { return p_.get(); }

  private:
    struct TraceCtx {
        TraceCallback f;
        std::exception_ptr error;
    };
    /// After a call that may trace: rethrow the callback's exception, else
    /// check the status.
    void after(FmsStatus status) {
        if (trace_ && trace_->error) {
            std::exception_ptr e = trace_->error;
            trace_->error = nullptr;
            std::rethrow_exception(e);
        }
        detail::check(status);
    }
    std::unique_ptr<FmsSim, detail::SimDeleter> p_;
    FmsLineInfo info_{};
    /// Where the trace callback lives (stable across moves of the Sim).
    std::unique_ptr<TraceCtx> trace_;
};

/// A trained policy, a dispatching rule or the rollout planner. Move-only;
/// decisions may come from many threads.
class Policy {
  public:
    /// A dispatching rule or the rollout planner for `line` by its
    /// `fmsched simulate --policy` name, e.g. "nearest-robot" or
    /// "rollout:fcfs-backlog:600:4" (fms_policy_rule).
    static Policy rule(const Line &line, const std::string &name) {
        FmsPolicy *p = nullptr;
        detail::check(fms_policy_rule(line.raw(), name.c_str(), &p));
        return Policy(p);
    }
    /// Start episode `seed`: restarts the random rule's and the planner's
    /// streams (fms_policy_reset).
    void reset(std::uint64_t seed) const { detail::check(fms_policy_reset(raw(), seed)); }
    /// Load and validate a policy file.
    static Policy load(const std::string &path) {
        FmsPolicy *p = nullptr;
        detail::check(fms_policy_load(path.c_str(), &p));
        return Policy(p);
    }
    /// Load and validate a policy from the bytes of a file (copied).
    static Policy from_bytes(const std::uint8_t *bytes, std::size_t len) {
        FmsPolicy *p = nullptr;
        detail::check(fms_policy_load_bytes(bytes, len, &p));
        return Policy(p);
    }
    /// What the file says about itself.
    FmsPolicyInfo info() const {
        FmsPolicyInfo out{};
        out.struct_size = sizeof out;
        detail::check(fms_policy_info(raw(), &out));
        return out;
    }
    /// Throws unless the policy fits `line`.
    void check_line(const Line &line) const {
        detail::check(fms_policy_check_line(raw(), line.raw()));
    }
    /// The action for `robot` from its policy input and mask.
    std::uint32_t decide(std::uint32_t robot, const std::vector<float> &obs,
                         const std::vector<std::uint8_t> &mask) const {
        std::uint32_t a = 0;
        detail::check(fms_policy_decide(raw(), robot, obs.data(), obs.size(), mask.data(),
                                        mask.size(), &a));
        return a;
    }
    /// The action for `robot` in the sim's current epoch.
    std::uint32_t decide_sim(const Sim &sim, std::uint32_t robot) const {
        std::uint32_t a = 0;
        detail::check(fms_policy_decide_sim(raw(), sim.raw(), robot, &a));
        return a;
    }
    /// The task for `robot` in a plant state a gateway reports.
    FmsAssignment decide_state(const Line &line, const FmsPlantState &state,
                               std::uint32_t robot) const {
        FmsAssignment a{};
        detail::check(fms_policy_decide_state(raw(), line.raw(), &state, robot, &a));
        return a;
    }
    /// The joint assignment of an epoch: one task per robot (wait for the
    /// busy ones), the idle robots deciding in robot order, each on the state
    /// with the earlier assignments applied.
    std::vector<FmsAssignment> decide_epoch(const Line &line, const FmsPlantState &state) const {
        std::vector<FmsAssignment> out(state.n_robots);
        detail::check(
            fms_policy_decide_epoch(raw(), line.raw(), &state, out.data(), out.size()));
        return out;
    }
    /// The C handle (still owned by this object).
    const FmsPolicy *raw() const noexcept { return p_.get(); }

  private:
    explicit Policy(FmsPolicy *p) : p_(p) {}
    std::unique_ptr<FmsPolicy, detail::PolicyDeleter> p_;
};

/// Progress of a training run (read the fields within struct_size): return
/// false to cancel.
using Progress = std::function<bool(const FmsTrainProgress &progress)>;

/// Default training options (fms_train_options_default).
inline FmsTrainOptions train_options() {
    FmsTrainOptions o;
    detail::check(fms_train_options_default(&o, sizeof o));
    return o;
}

/// Train a policy for `line` into `out_dir` (see fms_train). Throws Error
/// with FMS_CANCELLED when `progress` returned false, FMS_UNSUPPORTED in a
/// build without training. An exception thrown by `progress` cancels the
/// run and is rethrown here.
inline void train(const Line &line, const FmsTrainOptions &options, const std::string &out_dir,
                  Progress progress = {}) {
    struct Ctx {
        Progress *f;
        std::exception_ptr error;
    } ctx{&progress, nullptr};
    auto trampoline = [](void *user, const FmsTrainProgress *p) -> std::int32_t {
        auto *c = static_cast<Ctx *>(user);
        try {
            return (*c->f)(*p) ? 0 : 1;
        } catch (...) {
            c->error = std::current_exception();
            return 1;
        }
    };
    FmsStatus st = fms_train(line.raw(), &options, progress ? +trampoline : nullptr, &ctx,
                             out_dir.c_str());
    if (ctx.error) std::rethrow_exception(ctx.error);
    detail::check(st);
}

} // namespace fmsched

#endif // FMSCHED_HPP
