//! `fmsched._fmsched`: the Python extension module of fmsched (PyO3).
//!
//! A thin layer over the library's public Rust API: every call checks its
//! arguments and turns the library's `Error` into a Python exception, so no
//! input from Python can panic or crash the interpreter. Long loops
//! (`Sim.advance`, `Sim.run`, `simulate`, `train`) release the GIL.
//! The Python-facing documentation is in the docstrings here and in the
//! stubs (`python/fmsched/_fmsched.pyi`).

use fmsched::config;
use fmsched::env::{Action, ObsLayout};
use fmsched::eval;
use fmsched::policy::neural::NeuralPolicy;
use fmsched::policy::rollout::Rollout;
use fmsched::policy::{Epoch, Policy as RPolicy};
use fmsched::sim::trace::robot_name;
use fmsched::sim::MachineStatus;
use fmsched::{Error, Line as RLine, Rule, RuleKind, Sim as RSim};
use numpy::{PyArray1, PyArray2, PyArrayMethods};
use pyo3::create_exception;
use pyo3::exceptions::{
    PyFileNotFoundError, PyIndexError, PyKeyboardInterrupt, PyOSError, PyValueError,
};
use pyo3::prelude::*;
use pyo3::types::{PyDict, PyList};
use pyo3::IntoPyObjectExt;
use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard};

create_exception!(
    _fmsched,
    FmschedError,
    PyValueError,
    "Base class of fmsched's errors (a ValueError: every one is about bad input)."
);
create_exception!(
    _fmsched,
    LineError,
    FmschedError,
    "A line description that does not parse or is invalid; `issues` lists (field, problem) pairs."
);
create_exception!(
    _fmsched,
    ArgumentError,
    FmschedError,
    "An argument out of range or malformed; the message names it."
);
create_exception!(
    _fmsched,
    InfeasibleActionError,
    FmschedError,
    "An action the robot's mask forbids."
);
create_exception!(
    _fmsched,
    PolicyError,
    FmschedError,
    "A policy file that is malformed or does not fit the line."
);
create_exception!(
    _fmsched,
    TrainError,
    FmschedError,
    "Training failed (or the upper-bound LP did)."
);
create_exception!(
    _fmsched,
    EventBudgetError,
    FmschedError,
    "An episode needed more events than its budget (a line whose events come too fast for its horizon)."
);
create_exception!(
    _fmsched,
    TrainingCancelled,
    FmschedError,
    "train()'s progress callback returned False; the files were saved first."
);

/// The library's error as a Python exception.
fn py_err(py: Python<'_>, e: Error) -> PyErr {
    let msg = e.to_string();
    match e {
        Error::Yaml { .. } => LineError::new_err(msg),
        Error::Config { issues, .. } => {
            let err = LineError::new_err(msg);
            let pairs: Vec<(String, String)> =
                issues.into_iter().map(|i| (i.path, i.message)).collect();
            // Setting an attribute on a fresh exception cannot fail in
            // practice; if it did, the exception still says everything.
            let _ = err.value(py).setattr("issues", pairs);
            err
        }
        Error::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
            PyFileNotFoundError::new_err(msg)
        }
        Error::Io { .. } => PyOSError::new_err(msg),
        Error::InvalidArgument { .. } => ArgumentError::new_err(msg),
        Error::Infeasible { .. } => InfeasibleActionError::new_err(msg),
        Error::Policy { .. } => PolicyError::new_err(msg),
        Error::Bound(_) | Error::Train(_) => TrainError::new_err(msg),
        Error::Cancelled => PyKeyboardInterrupt::new_err(msg),
        Error::EventBudget { .. } => EventBudgetError::new_err(msg),
    }
}

trait OrPy<T> {
    fn or_py(self, py: Python<'_>) -> PyResult<T>;
}
impl<T> OrPy<T> for fmsched::Result<T> {
    fn or_py(self, py: Python<'_>) -> PyResult<T> {
        self.map_err(|e| py_err(py, e))
    }
}

fn arg_err(name: &str, message: impl std::fmt::Display) -> PyErr {
    ArgumentError::new_err(format!("invalid argument {name}: {message}"))
}

fn layout(name: &str) -> PyResult<ObsLayout> {
    ObsLayout::from_name(name).ok_or_else(|| {
        arg_err(
            "layout",
            format!("{name:?} is not an observation layout (paper, extended, team)"),
        )
    })
}

/// A JSON value (the library's serialised reports) as Python objects.
fn json_to_py<'py>(py: Python<'py>, v: &serde_json::Value) -> PyResult<Bound<'py, PyAny>> {
    use serde_json::Value;
    Ok(match v {
        Value::Null => py.None().into_bound(py),
        Value::Bool(b) => b.into_bound_py_any(py)?,
        Value::Number(n) => match (n.as_u64(), n.as_i64()) {
            (Some(u), _) => u.into_bound_py_any(py)?,
            (None, Some(i)) => i.into_bound_py_any(py)?,
            _ => n.as_f64().unwrap_or(f64::NAN).into_bound_py_any(py)?,
        },
        Value::String(s) => s.into_bound_py_any(py)?,
        Value::Array(a) => {
            let items = a
                .iter()
                .map(|x| json_to_py(py, x))
                .collect::<PyResult<Vec<_>>>()?;
            PyList::new(py, items)?.into_any()
        }
        Value::Object(o) => {
            let d = PyDict::new(py);
            for (k, x) in o {
                d.set_item(k, json_to_py(py, x)?)?;
            }
            d.into_any()
        }
    })
}

fn to_py<'py, T: serde::Serialize>(py: Python<'py>, v: &T) -> PyResult<Bound<'py, PyAny>> {
    let value = serde_json::to_value(v)
        .map_err(|e| FmschedError::new_err(format!("internal error serialising: {e}")))?;
    json_to_py(py, &value)
}

// ---------------------------------------------------------------- Line

/// A validated, immutable manufacturing line: machines, buffers, product
/// routes, robots, failures, demand.
///
/// Make one with `Line.from_yaml(text)` or `Line.from_file(path)`; a bad
/// description raises `LineError` naming every field that is wrong (its
/// `issues` attribute lists them as `(field, problem)` pairs).
#[pyclass(frozen, module = "fmsched")]
struct Line {
    inner: Arc<RLine>,
}

/// A line given as a `Line` or as a path to its YAML file.
fn line_of(obj: &Bound<'_, PyAny>) -> PyResult<Arc<RLine>> {
    if let Ok(l) = obj.cast::<Line>() {
        return Ok(l.get().inner.clone());
    }
    let path: PathBuf = obj.extract().map_err(|_| {
        arg_err(
            "line",
            format!(
                "expected an fmsched.Line or a path to a line file, got {}",
                obj.get_type()
                    .name()
                    .map(|n| n.to_string())
                    .unwrap_or_else(|_| "an object".into())
            ),
        )
    })?;
    config::load_line(&path).map(Arc::new).or_py(obj.py())
}

fn action_name(line: &RLine, a: usize) -> Option<String> {
    Some(match Action::decode(line, a)? {
        Action::Wait => "wait".to_string(),
        Action::Task { machine, load } => {
            let m = &line.machines[machine].name;
            match load {
                Some(l) => format!("serve {m}, load {}", line.products[l].name),
                None => format!("serve {m}, no load"),
            }
        }
    })
}

#[pymethods]
impl Line {
    /// Parse and validate a line from YAML text. `source` names the text in
    /// error messages.
    #[staticmethod]
    #[pyo3(signature = (text, source = "<string>"))]
    fn from_yaml(py: Python<'_>, text: &str, source: &str) -> PyResult<Line> {
        let line = config::parse_line(text, source).or_py(py)?;
        Ok(Line {
            inner: Arc::new(line),
        })
    }

    /// Read, parse and validate a line file (YAML).
    #[staticmethod]
    fn from_file(py: Python<'_>, path: PathBuf) -> PyResult<Line> {
        let line = config::load_line(&path).or_py(py)?;
        Ok(Line {
            inner: Arc::new(line),
        })
    }

    #[getter]
    fn name(&self) -> String {
        self.inner.name.clone()
    }
    #[getter]
    fn n_machines(&self) -> usize {
        self.inner.n_machines()
    }
    #[getter]
    fn n_buffers(&self) -> usize {
        self.inner.n_buffers()
    }
    #[getter]
    fn n_products(&self) -> usize {
        self.inner.n_products()
    }
    #[getter]
    fn n_robots(&self) -> usize {
        self.inner.n_robots()
    }
    /// Actions per robot: `M * (L + 1) + 1`, the last one waits.
    #[getter]
    fn n_actions(&self) -> usize {
        self.inner.n_actions()
    }
    /// Length of the shift, seconds.
    #[getter]
    fn horizon_s(&self) -> f64 {
        self.inner.horizon_s
    }
    /// The line's fingerprint (what a policy file records).
    #[getter]
    fn fingerprint(&self) -> u64 {
        self.inner.fingerprint()
    }
    /// Machine names, in line order.
    #[getter]
    fn machines(&self) -> Vec<String> {
        self.inner.machines.iter().map(|m| m.name.clone()).collect()
    }
    /// Product type names.
    #[getter]
    fn products(&self) -> Vec<String> {
        self.inner.products.iter().map(|p| p.name.clone()).collect()
    }
    /// Robot names (`R1`, `R2`, ...), as in traces and reports.
    #[getter]
    fn robots(&self) -> Vec<String> {
        (0..self.inner.n_robots()).map(robot_name).collect()
    }

    /// Observation length per robot in `layout` (paper, extended, team).
    #[pyo3(signature = (layout = "team"))]
    fn obs_len(&self, layout: &str) -> PyResult<usize> {
        Ok(self::layout(layout)?.len(&self.inner))
    }

    /// Length of the global state (`Sim.global_state`).
    #[getter]
    fn state_len(&self) -> usize {
        fmsched::env::state_len(&self.inner)
    }

    /// Length of the demand input (`Sim.demand_input`).
    #[getter]
    fn demand_len(&self) -> usize {
        fmsched::env::demand_len(&self.inner)
    }

    /// What action index `action` does, in words (`None` if out of range).
    fn action_name(&self, action: usize) -> Option<String> {
        action_name(&self.inner, action)
    }

    /// Action index `action` as `(machine, load)`: the machine index and
    /// the product type to load (`None`: no load); `None` for the wait.
    fn decode_action(&self, action: usize) -> PyResult<Option<(usize, Option<usize>)>> {
        match Action::decode(&self.inner, action) {
            None => Err(PyIndexError::new_err(format!(
                "action {action} is not below {}",
                self.inner.n_actions()
            ))),
            Some(Action::Wait) => Ok(None),
            Some(Action::Task { machine, load }) => Ok(Some((machine, load))),
        }
    }

    /// The line's dimensions and names as a dict.
    #[getter]
    fn info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let l = &*self.inner;
        let d = PyDict::new(py);
        d.set_item("name", &l.name)?;
        d.set_item("fingerprint", format!("{:016x}", l.fingerprint()))?;
        d.set_item("machines", self.machines())?;
        d.set_item("products", self.products())?;
        d.set_item("robots", self.robots())?;
        d.set_item("n_buffers", l.n_buffers())?;
        d.set_item("n_actions", l.n_actions())?;
        d.set_item("horizon_s", l.horizon_s)?;
        d.set_item("travel_s", l.travel_s)?;
        d.set_item("bottleneck", &l.machines[l.bottleneck].name)?;
        d.set_item("demand_rate_per_h", l.demand.rate_per_h)?;
        let obs = PyDict::new(py);
        for lay in [ObsLayout::Paper, ObsLayout::Extended, ObsLayout::Team] {
            obs.set_item(lay.name(), lay.len(l))?;
        }
        d.set_item("obs_len", obs)?;
        d.set_item("state_len", self.state_len())?;
        d.set_item("demand_len", self.demand_len())?;
        Ok(d)
    }

    /// What `fmsched check` reports, as a dict: per machine its cycle time,
    /// efficiency, load and utilisation, the bottleneck, and the expected
    /// upper bound on satisfied units per shift (an LP; raises if it fails).
    fn check<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let l = &*self.inner;
        let bound = fmsched::bound::expected_upper_bound(l).or_py(py)?;
        let d = self.info(py)?;
        let machines = PyList::empty(py);
        for (j, mc) in l.machines.iter().enumerate() {
            let m = PyDict::new(py);
            let rho = l.load(j);
            m.set_item("name", &mc.name)?;
            m.set_item("cycle_time_s", l.mean_cycle_time(j))?;
            m.set_item("efficiency", mc.efficiency())?;
            m.set_item("load_rho_s", rho)?;
            m.set_item("utilisation", rho * l.demand.rate_per_h / 3600.0)?;
            m.set_item("mtbf_min", mc.mtbf_s.map(|b| b / 60.0))?;
            m.set_item("mttr_min", mc.mtbf_s.map(|_| mc.mttr_s / 60.0))?;
            m.set_item("bottleneck", j == l.bottleneck)?;
            machines.append(m)?;
        }
        d.set_item("machines", machines)?;
        let h = l.horizon_s / 3600.0;
        let demand: f64 = (0..l.n_products())
            .map(|p| l.demand.expected(p, l.horizon_s))
            .sum();
        d.set_item("expected_demand", demand)?;
        d.set_item("upper_bound", bound)?;
        d.set_item(
            "upper_bound_satisfaction",
            if demand > 0.0 {
                (bound / demand).min(1.0)
            } else {
                1.0
            },
        )?;
        d.set_item("horizon_h", h)?;
        Ok(d)
    }

    fn __repr__(&self) -> String {
        let l = &*self.inner;
        format!(
            "Line({:?}: {} machines, {} products, {} robots, {} h)",
            l.name,
            l.n_machines(),
            l.n_products(),
            l.n_robots(),
            l.horizon_s / 3600.0
        )
    }
}

// ---------------------------------------------------------------- Sim

/// One episode (shift) of a line, simulated event by event.
///
/// `Sim(line, seed=1)` runs to the first decision epoch. At an epoch the
/// robots in `pending` wait for a decision: `act(robot, action)` assigns
/// one (strictly: a masked action raises `InfeasibleActionError`), in any
/// order, each seeing the assignments made before it; `advance()` runs to
/// the next epoch (robots left unassigned wait) and returns
/// `(time_s, reward, done)` with the reward of Eq. 6. Same seed, same
/// episode, bit for bit, as `fmsched simulate` (episode i of a run from
/// seed S has seed S + i).
#[pyclass(module = "fmsched")]
struct Sim {
    sim: RSim,
    mask: Vec<bool>,
}

fn check_robot(line: &RLine, robot: usize) -> PyResult<()> {
    if robot >= line.n_robots() {
        return Err(PyIndexError::new_err(format!(
            "robot {robot} is not below the line's {} robots",
            line.n_robots()
        )));
    }
    Ok(())
}

/// `out` (a 1-D array of `n` elements) or a new array of zeros.
fn out_or_new<'py, T: numpy::Element>(
    py: Python<'py>,
    out: Option<Bound<'py, PyArray1<T>>>,
    n: usize,
) -> PyResult<Bound<'py, PyArray1<T>>> {
    match out {
        Some(a) => {
            let len = a.len()?;
            if len != n {
                return Err(arg_err(
                    "out",
                    format!("has {len} elements, {n} are needed"),
                ));
            }
            Ok(a)
        }
        None => Ok(PyArray1::zeros(py, n, false)),
    }
}

fn fill<'py, T: numpy::Element>(
    a: &Bound<'py, PyArray1<T>>,
    f: impl FnOnce(&mut [T]),
) -> PyResult<()> {
    let mut rw = a
        .try_readwrite()
        .map_err(|e| arg_err("out", format!("cannot be written: {e}")))?;
    let s = rw
        .as_slice_mut()
        .map_err(|e| arg_err("out", format!("must be contiguous: {e}")))?;
    f(s);
    Ok(())
}

fn status_name(s: MachineStatus) -> &'static str {
    match s {
        MachineStatus::Busy => "busy",
        MachineStatus::Down => "down",
        MachineStatus::Starved => "starved",
        MachineStatus::Blocked => "blocked",
        MachineStatus::Waiting => "waiting",
    }
}

#[pymethods]
impl Sim {
    #[new]
    #[pyo3(signature = (line, seed = 1))]
    fn new(line: &Bound<'_, PyAny>, seed: u64) -> PyResult<Sim> {
        let line = line_of(line)?;
        let n = line.n_actions();
        Ok(Sim {
            sim: RSim::new(line, seed),
            mask: vec![false; n],
        })
    }

    /// Start the episode `seed` again, run to its first epoch.
    fn reset(&mut self, seed: u64) {
        self.sim.reset(seed);
    }

    /// The line simulated.
    #[getter]
    fn line(&self) -> Line {
        Line {
            inner: self.sim.line().clone(),
        }
    }
    /// The episode's seed.
    #[getter]
    fn seed(&self) -> u64 {
        self.sim.seed()
    }
    /// Simulation time, seconds since the shift began.
    #[getter]
    fn time_s(&self) -> f64 {
        self.sim.time_s()
    }
    /// Whether the shift has ended.
    #[getter]
    fn done(&self) -> bool {
        self.sim.done()
    }
    /// Robots to decide at this epoch, in robot order (empty when done).
    #[getter]
    fn pending(&self) -> Vec<u32> {
        self.sim.pending().to_vec()
    }
    /// Whether `robot` is pending and has not acted yet in this epoch.
    fn awaits(&self, robot: usize) -> PyResult<bool> {
        check_robot(self.sim.line(), robot)?;
        Ok(self.sim.awaits(robot))
    }
    /// The first pending robot that has not acted yet in this epoch, in
    /// robot order (None when every pending robot has acted, or the shift
    /// has ended): whose turn it is.
    #[getter]
    fn next_robot(&self) -> Option<u32> {
        self.sim
            .pending()
            .iter()
            .copied()
            .find(|&r| self.sim.awaits(r as usize))
    }
    /// Per robot, the action applied in this epoch (the wait until it acts).
    #[getter]
    fn epoch_actions(&self) -> Vec<u32> {
        self.sim.epoch_actions().to_vec()
    }
    /// Decision epochs opened so far in the episode.
    #[getter]
    fn epoch(&self) -> u64 {
        self.sim.epoch()
    }
    /// Decisions made so far (one per robot per epoch).
    #[getter]
    fn decisions(&self) -> u64 {
        self.sim.decisions()
    }
    /// Sum of the rewards (Eq. 6) so far.
    #[getter]
    fn total_reward(&self) -> f64 {
        self.sim.total_reward()
    }

    /// Robot `robot`'s observation in `layout` (paper, extended, team) as a
    /// float32 array; written into `out` without a copy when given.
    #[pyo3(signature = (robot, layout = "team", out = None))]
    fn observe<'py>(
        &self,
        py: Python<'py>,
        robot: usize,
        layout: &str,
        out: Option<Bound<'py, PyArray1<f32>>>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let lay = self::layout(layout)?;
        check_robot(self.sim.line(), robot)?;
        let a = out_or_new(py, out, lay.len(self.sim.line()))?;
        fill(&a, |s| self.sim.observe(robot, lay, s))?;
        Ok(a)
    }

    /// The global state the critics see (float32), into `out` if given.
    #[pyo3(signature = (out = None))]
    fn global_state<'py>(
        &self,
        py: Python<'py>,
        out: Option<Bound<'py, PyArray1<f32>>>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let a = out_or_new(py, out, fmsched::env::state_len(self.sim.line()))?;
        fill(&a, |s| self.sim.global_state(s))?;
        Ok(a)
    }

    /// The demand input of the modified MADDPG's parallel layer (float32).
    #[pyo3(signature = (out = None))]
    fn demand_input<'py>(
        &self,
        py: Python<'py>,
        out: Option<Bound<'py, PyArray1<f32>>>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let a = out_or_new(py, out, fmsched::env::demand_len(self.sim.line()))?;
        fill(&a, |s| self.sim.demand_input(s))?;
        Ok(a)
    }

    /// Robot `robot`'s action mask (bool, length `n_actions`); a robot that
    /// is not pending, or has acted, may only wait (the last action).
    #[pyo3(signature = (robot, out = None))]
    fn action_mask<'py>(
        &self,
        py: Python<'py>,
        robot: usize,
        out: Option<Bound<'py, PyArray1<bool>>>,
    ) -> PyResult<Bound<'py, PyArray1<bool>>> {
        check_robot(self.sim.line(), robot)?;
        let a = out_or_new(py, out, self.sim.line().n_actions())?;
        fill(&a, |s| self.sim.action_mask(robot, s))?;
        Ok(a)
    }

    /// Every robot's mask, shape `(n_robots, n_actions)`.
    fn action_masks<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyArray2<bool>>> {
        let (n, a) = (self.sim.line().n_robots(), self.sim.line().n_actions());
        let mut all = Vec::with_capacity(n * a);
        for r in 0..n {
            self.sim.action_mask(r, &mut self.mask);
            all.extend_from_slice(&self.mask);
        }
        PyArray1::from_vec(py, all).reshape([n, a])
    }

    /// Assign `action` to `robot` at this epoch. Strict: an action the mask
    /// forbids raises `InfeasibleActionError` and changes nothing.
    fn act(&mut self, py: Python<'_>, robot: usize, action: usize) -> PyResult<()> {
        self.sim.act(robot, action).or_py(py)
    }

    /// Assign `action` to `robot`, a wait in place of an infeasible action
    /// (the training rule); returns the action applied.
    fn act_or_wait(&mut self, robot: usize, action: usize) -> PyResult<usize> {
        check_robot(self.sim.line(), robot)?;
        Ok(self.sim.act_or_wait(robot, action))
    }

    /// Run to the next decision epoch or the end of the shift (robots of this
    /// epoch that have not acted wait). Returns `(time_s, reward, done)`,
    /// the reward of Eq. 6 for the interval. Releases the GIL.
    fn advance(&mut self, py: Python<'_>) -> (f64, f64, bool) {
        let sim = &mut self.sim;
        let s = py.detach(|| sim.advance());
        (s.time_s, s.reward, s.done)
    }

    /// Run the rest of the episode under `policy` (each epoch decided
    /// jointly, strictly, as `fmsched simulate` does) and return the sum of
    /// the rewards from here on. Releases the GIL.
    fn run(&mut self, py: Python<'_>, policy: &Policy) -> PyResult<f64> {
        let mut guard = policy.lock(py)?;
        guard.check_line(self.sim.line()).or_py(py)?;
        let (sim, mask) = (&mut self.sim, &mut self.mask);
        let inner = &mut *guard;
        py.detach(|| -> fmsched::Result<f64> {
            let mut total = 0.0;
            while !sim.done() {
                inner.kind.decide_epoch(&mut Epoch::strict(sim, mask))?;
                total += sim.advance().reward;
            }
            Ok(total)
        })
        .or_py(py)
    }

    /// Machine `machine`'s status: busy, down, starved, blocked or waiting.
    fn machine_status(&self, machine: usize) -> PyResult<&'static str> {
        let m = self.sim.line().n_machines();
        if machine >= m {
            return Err(PyIndexError::new_err(format!(
                "machine {machine} is not below the line's {m} machines"
            )));
        }
        Ok(status_name(self.sim.machine_status(machine)))
    }

    /// The plant state, as a gateway reports it (docs/c-abi.md): a dict of
    /// numpy arrays (machines' `up`, `assigned`, `finished`, `product`;
    /// `buffer_parts` (M-1, L), `buffer_free`; robots' `robot_machine`,
    /// `robot_busy`, `robot_dest`, `robot_free_at`; `demand`, `produced`)
    /// and `time_s`.
    fn plant_state<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let ps = self.sim.plant_state();
        let line = self.sim.line();
        let d = PyDict::new(py);
        d.set_item("time_s", ps.time_s)?;
        let ms = ps.machines;
        d.set_item("up", PyArray1::from_iter(py, ms.iter().map(|m| m.up)))?;
        d.set_item(
            "assigned",
            PyArray1::from_iter(py, ms.iter().map(|m| m.assigned)),
        )?;
        d.set_item(
            "finished",
            PyArray1::from_iter(py, ms.iter().map(|m| m.finished)),
        )?;
        d.set_item(
            "product",
            PyArray1::from_iter(py, ms.iter().map(|m| m.product)),
        )?;
        d.set_item(
            "buffer_parts",
            PyArray1::from_slice(py, ps.buffer_parts)
                .reshape([line.n_buffers(), line.n_products()])?,
        )?;
        d.set_item("buffer_free", PyArray1::from_slice(py, ps.buffer_free))?;
        d.set_item("robot_machine", PyArray1::from_slice(py, ps.robot_machine))?;
        d.set_item("robot_busy", PyArray1::from_slice(py, ps.robot_busy))?;
        d.set_item("robot_dest", PyArray1::from_slice(py, ps.robot_dest))?;
        d.set_item("robot_free_at", PyArray1::from_slice(py, ps.robot_free_at))?;
        d.set_item("demand", PyArray1::from_slice(py, ps.demand))?;
        d.set_item("produced", PyArray1::from_slice(py, ps.produced))?;
        Ok(d)
    }

    /// The episode's metrics so far as a dict (what `fmsched simulate
    /// --episodes-csv` reports per episode: satisfaction, attainment,
    /// bound, produced, demand, PPL, reward, time shares...). With
    /// `bound=True` the upper-bound LP is solved for the realised downtimes
    /// and demand (`bound` is None if it failed).
    #[pyo3(signature = (bound = true))]
    fn metrics<'py>(&self, py: Python<'py>, bound: bool) -> PyResult<Bound<'py, PyAny>> {
        let sim = &self.sim;
        let m = py.detach(|| {
            if bound {
                sim.metrics()
            } else {
                sim.metrics_without_bound()
            }
        });
        to_py(py, &m)
    }

    /// An independent copy of this simulator, at the same point.
    fn copy(&self) -> Sim {
        Sim {
            sim: self.sim.clone(),
            mask: self.mask.clone(),
        }
    }

    fn __copy__(&self) -> Sim {
        self.copy()
    }

    fn __repr__(&self) -> String {
        format!(
            "Sim({:?}, seed={}, t={:.1}s, epoch={}, pending={:?}{})",
            self.sim.line().name,
            self.sim.seed(),
            self.sim.time_s(),
            self.sim.epoch(),
            self.sim.pending(),
            if self.sim.done() { ", done" } else { "" }
        )
    }
}

// ---------------------------------------------------------------- Policy

/// What decides: a trained actor, a rule, or the planner.
#[derive(Clone)]
enum Kind {
    Neural(NeuralPolicy),
    /// Boxed: a rule's scratch is larger than a trained policy's handle.
    Rule(Box<Rule>),
    /// The planner and the line it was made for (its base rule and
    /// futures depend on the line).
    Rollout(Arc<RLine>, Box<Rollout>),
}

impl RPolicy for Kind {
    fn name(&self) -> String {
        match self {
            Kind::Neural(p) => p.name(),
            Kind::Rule(p) => p.name(),
            Kind::Rollout(_, p) => p.name(),
        }
    }
    fn reset(&mut self, seed: u64) {
        match self {
            Kind::Neural(p) => p.reset(seed),
            Kind::Rule(p) => p.reset(seed),
            Kind::Rollout(_, p) => p.reset(seed),
        }
    }
    fn decide(&mut self, sim: &RSim, robot: usize, mask: &[bool]) -> usize {
        match self {
            Kind::Neural(p) => p.decide(sim, robot, mask),
            Kind::Rule(p) => p.decide(sim, robot, mask),
            Kind::Rollout(_, p) => p.decide(sim, robot, mask),
        }
    }
    fn decide_epoch(&mut self, epoch: &mut Epoch<'_>) -> fmsched::Result<()> {
        match self {
            Kind::Neural(p) => p.decide_epoch(epoch),
            Kind::Rule(p) => p.decide_epoch(epoch),
            Kind::Rollout(_, p) => p.decide_epoch(epoch),
        }
    }
}

struct PolicyInner {
    kind: Kind,
    /// Scratch of `decide_epoch` (a copy of the simulator).
    scratch: Option<Box<(RSim, Vec<bool>)>>,
    mask: Vec<bool>,
}

impl PolicyInner {
    /// Whether the policy can decide on `line`.
    fn check_line(&self, line: &RLine) -> fmsched::Result<()> {
        match &self.kind {
            Kind::Neural(p) => p.check_line(line),
            Kind::Rule(_) => Ok(()),
            Kind::Rollout(own, _) => {
                for (what, a, b) in [
                    ("machines", own.n_machines(), line.n_machines()),
                    ("product types", own.n_products(), line.n_products()),
                    ("robots", own.n_robots(), line.n_robots()),
                ] {
                    if a != b {
                        return Err(Error::Policy {
                            file: "rollout".into(),
                            message: format!(
                                "the planner was made for a line of {a} {what}; this line has {b}"
                            ),
                        });
                    }
                }
                Ok(())
            }
        }
    }
}

/// A scheduling policy: a trained actor (`Policy.load(path)`), a
/// dispatching rule or the rollout planner (`Policy.rule(name, line)`), or
/// whatever `fmsched simulate --policy SPEC` accepts (`Policy.from_spec`).
///
/// `decide(sim, robot)` answers for one robot (the robots before it in
/// robot order already assigned); `decide_epoch(sim)` for every pending
/// robot at once, the policy's joint decision (which is what `fmsched
/// simulate` applies). A policy keeps state (the random rule's stream, the
/// planner's futures): call `reset(seed)` at the start of each episode.
#[pyclass(frozen, module = "fmsched")]
struct Policy {
    inner: Mutex<PolicyInner>,
    name: String,
}

impl Policy {
    fn of(kind: Kind) -> Policy {
        Policy {
            name: kind.name(),
            inner: Mutex::new(PolicyInner {
                kind,
                scratch: None,
                mask: Vec::new(),
            }),
        }
    }
    /// The policy's state. Another thread may hold it with the GIL
    /// released (`Sim.run`, `simulate`, the planner's `decide`): wait for
    /// it without the GIL, or that thread could never take the GIL back.
    fn lock(&self, py: Python<'_>) -> PyResult<MutexGuard<'_, PolicyInner>> {
        use std::sync::TryLockError;
        loop {
            match self.inner.try_lock() {
                Ok(g) => return Ok(g),
                Err(TryLockError::WouldBlock) => {
                    py.detach(|| std::thread::sleep(std::time::Duration::from_micros(50)))
                }
                // A poisoned lock means an earlier call panicked (PyO3 turned
                // it into PanicException); the scratch state may be half-written.
                Err(TryLockError::Poisoned(_)) => {
                    return Err(FmschedError::new_err(
                        "an earlier call on this policy failed inside; make a new one",
                    ))
                }
            }
        }
    }
    fn kind_clone(&self, py: Python<'_>) -> PyResult<Kind> {
        Ok(self.lock(py)?.kind.clone())
    }
}

fn known_rules() -> String {
    RuleKind::ALL.map(RuleKind::name).join(", ")
}

#[pymethods]
impl Policy {
    /// Load a trained policy file (`*.safetensors`, as `fmsched train`
    /// writes it). Raises `PolicyError` if it is malformed.
    #[staticmethod]
    fn load(py: Python<'_>, path: PathBuf) -> PyResult<Policy> {
        let p = NeuralPolicy::load(&path).or_py(py)?;
        Ok(Policy::of(Kind::Neural(p)))
    }

    /// A dispatching rule by name (`Policy.rules()` lists them), or the
    /// lookahead planner: `rollout` (over the line's best rule) or
    /// `rollout:RULE[:HORIZON_S[:FUTURES[:WAIT_MARGIN|nowait]]]`. The
    /// planner needs the line; a rule takes it only to be uniform.
    #[staticmethod]
    #[pyo3(signature = (name, line = None))]
    fn rule(py: Python<'_>, name: &str, line: Option<&Bound<'_, PyAny>>) -> PyResult<Policy> {
        if let Some(k) = RuleKind::from_name(name) {
            if let Some(l) = line {
                line_of(l)?;
            }
            return Ok(Policy::of(Kind::Rule(Box::new(Rule::new(k)))));
        }
        if name == "rollout" || name.starts_with("rollout:") {
            let line = line
                .ok_or_else(|| arg_err("line", "the rollout planner needs the line it plans on"))?;
            let line = line_of(line)?;
            let r = Rollout::from_spec(name, &line, "name").or_py(py)?;
            return Ok(Policy::of(Kind::Rollout(line, Box::new(r))));
        }
        Err(arg_err(
            "name",
            format!(
                "{name:?} is not a rule (known rules: {}) nor the rollout planner (rollout, rollout:RULE...)",
                known_rules()
            ),
        ))
    }

    /// What `fmsched simulate --policy SPEC` accepts: a rule name, the
    /// planner (`rollout...`) or a policy file, checked against `line`.
    #[staticmethod]
    fn from_spec(py: Python<'_>, spec: &str, line: &Bound<'_, PyAny>) -> PyResult<Policy> {
        let l = line_of(line)?;
        if RuleKind::from_name(spec).is_some() || spec == "rollout" || spec.starts_with("rollout:")
        {
            return Policy::rule(py, spec, Some(line));
        }
        let path = std::path::Path::new(spec);
        if !(spec.ends_with(".safetensors") || path.is_file()) {
            return Err(arg_err(
                "spec",
                format!(
                    "unknown policy {spec:?}: not a rule (known rules: {}), not the rollout \
                     planner (rollout) and not a policy file (*.safetensors)",
                    known_rules()
                ),
            ));
        }
        let p = NeuralPolicy::load(path).or_py(py)?;
        p.check_line(&l).or_py(py)?;
        Ok(Policy::of(Kind::Neural(p)))
    }

    /// The dispatching rules' names.
    #[staticmethod]
    fn rules() -> Vec<&'static str> {
        RuleKind::ALL.map(RuleKind::name).to_vec()
    }

    /// The policy's name, as reports print it.
    #[getter]
    fn name(&self) -> String {
        self.name.clone()
    }

    /// `trained`, `rule` or `planner`.
    #[getter]
    fn kind(&self, py: Python<'_>) -> PyResult<&'static str> {
        Ok(match self.lock(py)?.kind {
            Kind::Neural(_) => "trained",
            Kind::Rule(_) => "rule",
            Kind::Rollout(..) => "planner",
        })
    }

    /// A trained policy's metadata (algorithm, actor, layout, dimensions,
    /// the line it was trained on, extra keys); for a rule or the planner
    /// its name and kind.
    #[getter]
    fn info<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let g = self.lock(py)?;
        let d = PyDict::new(py);
        d.set_item("name", &self.name)?;
        if let Kind::Neural(p) = &g.kind {
            let m = p.meta();
            d.set_item("kind", "trained")?;
            d.set_item("algo", &m.algo)?;
            d.set_item("actor", m.actor.name())?;
            d.set_item("obs_layout", m.obs_layout.name())?;
            d.set_item("n_machines", m.n_machines)?;
            d.set_item("n_products", m.n_products)?;
            d.set_item("n_robots", m.n_robots)?;
            d.set_item("n_actions", m.n_actions)?;
            d.set_item("obs_len", m.obs_len)?;
            d.set_item("line_name", &m.line_name)?;
            d.set_item("line_fingerprint", format!("{:016x}", m.line_fingerprint))?;
            d.set_item("fmsched_version", &m.fmsched_version)?;
            d.set_item("extra", m.extra.clone())?;
            d.set_item("source", p.source())?;
        } else {
            let kind = if matches!(g.kind, Kind::Rule(_)) {
                "rule"
            } else {
                "planner"
            };
            d.set_item("kind", kind)?;
        }
        Ok(d)
    }

    /// Whether the policy fits `line` (raises `PolicyError` if not).
    fn check_line(&self, py: Python<'_>, line: &Bound<'_, PyAny>) -> PyResult<()> {
        let l = line_of(line)?;
        self.lock(py)?.check_line(&l).or_py(py)
    }

    /// Start of an episode: the random rule and the planner reseed.
    fn reset(&self, py: Python<'_>, seed: u64) -> PyResult<()> {
        self.lock(py)?.kind.reset(seed);
        Ok(())
    }

    /// The action for `robot` in `sim` now (the robots before it in robot
    /// order already assigned). A robot that is not pending gets the wait.
    /// Releases the GIL (the planner takes a while).
    fn decide(&self, py: Python<'_>, sim: &Bound<'_, Sim>, robot: usize) -> PyResult<usize> {
        let sim = sim.try_borrow().map_err(|_| arg_err("sim", "is in use"))?;
        let s = &sim.sim;
        check_robot(s.line(), robot)?;
        let mut g = self.lock(py)?;
        g.check_line(s.line()).or_py(py)?;
        let inner = &mut *g;
        let (kind, mask) = (&mut inner.kind, &mut inner.mask);
        mask.resize(s.line().n_actions(), false);
        Ok(py.detach(|| {
            s.action_mask(robot, mask);
            kind.decide(s, robot, mask)
        }))
    }

    /// The policy's joint decision at `sim`'s epoch: a list with every
    /// robot's action (the wait for robots not pending). With
    /// `apply=False` (the default) `sim` is left as it is; with
    /// `apply=True` the actions are assigned in it (what `fmsched
    /// simulate` does before it advances). Releases the GIL.
    #[pyo3(signature = (sim, apply = false))]
    fn decide_epoch(
        &self,
        py: Python<'_>,
        sim: &Bound<'_, Sim>,
        apply: bool,
    ) -> PyResult<Vec<u32>> {
        let mut g = self.lock(py)?;
        let mut simref = sim
            .try_borrow_mut()
            .map_err(|_| arg_err("sim", "is in use"))?;
        let simref = &mut *simref;
        g.check_line(simref.sim.line()).or_py(py)?;
        let inner = &mut *g;
        if apply {
            let (s, mask) = (&mut simref.sim, &mut simref.mask);
            let kind = &mut inner.kind;
            py.detach(|| kind.decide_epoch(&mut Epoch::strict(s, mask)))
                .or_py(py)?;
            return Ok(s.epoch_actions().to_vec());
        }
        let s = &simref.sim;
        let fits = matches!(&inner.scratch, Some(b) if Arc::ptr_eq(b.0.line(), s.line()));
        if !fits {
            inner.scratch = Some(Box::new((s.clone(), Vec::new())));
        }
        let (kind, scratch) = (&mut inner.kind, &mut inner.scratch);
        py.detach(|| -> fmsched::Result<Vec<u32>> {
            let b = scratch.as_deref_mut().expect("set above");
            b.0.copy_from(s);
            let (copy, mask) = (&mut b.0, &mut b.1);
            kind.decide_epoch(&mut Epoch::strict(copy, mask))?;
            Ok(copy.epoch_actions().to_vec())
        })
        .or_py(py)
    }

    fn __repr__(&self) -> String {
        format!("Policy({:?})", self.name)
    }
}

// ---------------------------------------------------------------- simulate

/// Run `episodes` episodes of `line` under `policy` from `seed` (episode i
/// has seed `seed + i`) over `threads` threads (default: the cores), as
/// `fmsched simulate` does, and return what `fmsched simulate --json`
/// prints as a dict; with `per_episode=True` also the list of every
/// episode's metrics under `"per_episode"`. Same result for any thread
/// count. Releases the GIL.
#[pyfunction]
#[pyo3(signature = (line, policy, episodes = 100, seed = 1, threads = None, per_episode = false))]
fn simulate<'py>(
    py: Python<'py>,
    line: &Bound<'py, PyAny>,
    policy: &Bound<'py, PyAny>,
    episodes: usize,
    seed: u64,
    threads: Option<usize>,
    per_episode: bool,
) -> PyResult<Bound<'py, PyAny>> {
    let line = line_of(line)?;
    if episodes == 0 {
        return Err(arg_err("episodes", "must be at least 1"));
    }
    let (spec, kind) = if let Ok(p) = policy.cast::<Policy>() {
        let p = p.get();
        p.lock(py)?.check_line(&line).or_py(py)?;
        (p.name.clone(), p.kind_clone(py)?)
    } else if let Ok(s) = policy.extract::<String>() {
        let l = Line {
            inner: line.clone(),
        }
        .into_pyobject(py)?;
        let p = Policy::from_spec(py, &s, l.as_any())?;
        let k = p.kind_clone(py)?;
        (s, k)
    } else {
        return Err(arg_err(
            "policy",
            "expected an fmsched.Policy or a policy spec (rule name, rollout, file)",
        ));
    };
    let threads = threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .clamp(1, 4096)
        .min(episodes);
    let proto = Mutex::new(kind);
    let make = || -> fmsched::Result<Kind> {
        proto
            .lock()
            .map(|k| k.clone())
            .map_err(|_| Error::Train("policy lock poisoned".into()))
    };
    let t0 = std::time::Instant::now();
    let (metrics, times) = py
        .detach(|| eval::run_episodes_timed(&line, make, episodes, seed, threads, &|| {}))
        .or_py(py)?;
    let wall = t0.elapsed().as_secs_f64();
    let summary =
        eval::Summary::new(&line, &spec, seed, &metrics).with_timing(wall, threads, times);
    let d = to_py(py, &summary)?;
    if per_episode {
        d.set_item("per_episode", to_py(py, &metrics)?)?;
    }
    Ok(d)
}

/// Decisions per second of the agent loop in Rust: for every pending robot
/// at every epoch, its observation (`layout`) and mask are computed, then
/// `policy.decide` and `act`; then `advance`. The same loop as a
/// PettingZoo AEC episode (`bench/aec_speed.py` compares the two). Returns
/// `(decisions, seconds)`. Releases the GIL.
#[pyfunction]
#[pyo3(signature = (line, policy, episodes, seed = 1, layout = "team"))]
fn agent_loop_rust(
    py: Python<'_>,
    line: &Bound<'_, PyAny>,
    policy: &Policy,
    episodes: usize,
    seed: u64,
    layout: &str,
) -> PyResult<(u64, f64)> {
    let line = line_of(line)?;
    let lay = self::layout(layout)?;
    let mut g = policy.lock(py)?;
    g.check_line(&line).or_py(py)?;
    let kind = &mut g.kind;
    py.detach(|| -> fmsched::Result<(u64, f64)> {
        let mut sim = RSim::new(line.clone(), seed);
        let mut obs = vec![0.0f32; lay.len(&line)];
        let mut mask = vec![false; line.n_actions()];
        let mut n = 0u64;
        let t0 = std::time::Instant::now();
        for e in 0..episodes {
            let s = seed.wrapping_add(e as u64);
            sim.reset(s);
            kind.reset(s);
            while !sim.done() {
                for k in 0..sim.pending().len() {
                    let r = sim.pending()[k] as usize;
                    sim.observe(r, lay, &mut obs);
                    sim.action_mask(r, &mut mask);
                    std::hint::black_box(&obs);
                    let a = kind.decide(&sim, r, &mask);
                    sim.act(r, a)?;
                    n += 1;
                }
                sim.advance();
            }
        }
        Ok((n, t0.elapsed().as_secs_f64()))
    })
    .or_py(py)
}

// ---------------------------------------------------------------- train

/// Train a policy on `line` and write `out/{policy.safetensors,
/// checkpoint.safetensors, replay/, curve.csv, curve.png}` (atomically), as
/// `fmsched train` does. `hyper` overrides the line's `training:` keys
/// (the same names). `progress(report)` is called after every episode
/// with a dict (episode, episodes, reward, satisfaction, produced,
/// updates, updates_per_s, wall_s, validation); returning `False` stops
/// the run after saving (raises `TrainingCancelled`). Ctrl-C stops it the
/// same way and raises `KeyboardInterrupt` once the files are saved.
/// Releases the GIL while it trains. Returns a dict of what was written.
#[pyfunction]
#[pyo3(signature = (line, out, algo = "modified-maddpg", episodes = 150, seed = 0, obs = "team", init = None, resume = false, hyper = None, progress = None))]
#[allow(clippy::too_many_arguments)]
fn train<'py>(
    py: Python<'py>,
    line: &Bound<'py, PyAny>,
    out: PathBuf,
    algo: &str,
    episodes: usize,
    seed: u64,
    obs: &str,
    init: Option<PathBuf>,
    resume: bool,
    hyper: Option<&Bound<'py, PyDict>>,
    progress: Option<Bound<'py, PyAny>>,
) -> PyResult<Bound<'py, PyDict>> {
    use fmsched::learn::{self, Algo, HyperParams, TrainOptions};
    let line = line_of(line)?;
    let algo = Algo::from_name(algo).ok_or_else(|| {
        arg_err(
            "algo",
            format!("{algo:?} is not modified-maddpg, maddpg, ddpg or dqn"),
        )
    })?;
    if episodes == 0 {
        return Err(arg_err("episodes", "must be at least 1"));
    }
    let mut h = HyperParams::from_line(&line).or_py(py)?;
    if let Some(map) = hyper {
        let json = py.import("json")?;
        for (k, v) in map.iter() {
            let key: String = k
                .extract()
                .map_err(|_| arg_err("hyper", "keys must be strings"))?;
            let text: String = json
                .call_method1("dumps", (v,))
                .and_then(|t| t.extract())
                .map_err(|e| arg_err(&format!("hyper[{key:?}]"), format!("not JSON: {e}")))?;
            let value: serde_json::Value =
                serde_json::from_str(&text).map_err(|e| arg_err(&format!("hyper[{key:?}]"), e))?;
            h.set(&format!("hyper[{key:?}]"), &key, &value).or_py(py)?;
        }
        h.validate("hyper").or_py(py)?;
    }
    if let Some(cb) = &progress {
        if !cb.is_callable() {
            return Err(arg_err("progress", "must be callable"));
        }
    }
    let opts = TrainOptions {
        algo,
        episodes,
        seed,
        obs: self::layout(obs)?,
        init,
        resume,
        hyper: h,
    };
    let progress = progress.map(|p| p.unbind());
    let mut raised: Option<PyErr> = None;
    let mut stopped = false;
    let result = {
        let raised = &mut raised;
        let stopped = &mut stopped;
        let progress = &progress;
        let (line, opts, out) = (&line, &opts, &out);
        py.detach(move || {
            let mut report = |r: &learn::EpisodeReport| -> bool {
                Python::attach(|py| {
                    if let Err(e) = py.check_signals() {
                        *raised = Some(e);
                        return false;
                    }
                    // Inside a long step (the demonstrator check, a
                    // validation) the library calls in too, so that Ctrl-C
                    // above stops it within a shift; the Python callback
                    // is called once per episode, as documented.
                    if r.phase != learn::TrainPhase::Episode {
                        return true;
                    }
                    let Some(cb) = progress else { return true };
                    let call = || -> PyResult<bool> {
                        let d = PyDict::new(py);
                        d.set_item("episode", r.episode)?;
                        d.set_item("episodes", r.episodes)?;
                        d.set_item("reward", r.reward)?;
                        d.set_item("satisfaction", r.satisfaction)?;
                        d.set_item("produced", r.produced.clone())?;
                        d.set_item("updates", r.updates)?;
                        d.set_item("updates_per_s", r.updates_per_s)?;
                        d.set_item("wall_s", r.wall_s)?;
                        d.set_item("validation", r.validation)?;
                        let ret = cb.bind(py).call1((d,))?;
                        // Only an explicit False stops (None: go on).
                        Ok(!matches!(ret.extract::<bool>(), Ok(false)))
                    };
                    match call() {
                        Ok(true) => true,
                        Ok(false) => {
                            *stopped = true;
                            false
                        }
                        Err(e) => {
                            *raised = Some(e);
                            false
                        }
                    }
                })
            };
            learn::train(line, opts, out, &mut report)
        })
    };
    match result {
        Ok(s) => {
            let d = PyDict::new(py);
            d.set_item("episodes_done", s.episodes_done)?;
            d.set_item("policy", s.policy_path)?;
            d.set_item("checkpoint", s.checkpoint_path)?;
            d.set_item("curve_csv", s.curve_csv)?;
            d.set_item("curve_png", s.curve_png)?;
            d.set_item("transferred", s.transferred)?;
            d.set_item("updates", s.updates)?;
            d.set_item("selected", s.selected)?;
            Ok(d)
        }
        Err(Error::Cancelled) => Err(match (raised, stopped) {
            (Some(e), _) => e,
            (None, true) => TrainingCancelled::new_err(format!(
                "the progress callback returned False; {} holds what was saved",
                out.display()
            )),
            (None, false) => PyKeyboardInterrupt::new_err("training cancelled"),
        }),
        Err(e) => Err(raised.unwrap_or_else(|| py_err(py, e))),
    }
}

/// The Python module `fmsched._fmsched` (re-exported by `fmsched`).
#[pymodule]
fn _fmsched(m: &Bound<'_, PyModule>) -> PyResult<()> {
    let py = m.py();
    m.add_class::<Line>()?;
    m.add_class::<Sim>()?;
    m.add_class::<Policy>()?;
    m.add_function(wrap_pyfunction!(simulate, m)?)?;
    m.add_function(wrap_pyfunction!(train, m)?)?;
    m.add_function(wrap_pyfunction!(agent_loop_rust, m)?)?;
    m.add("FmschedError", py.get_type::<FmschedError>())?;
    m.add("LineError", py.get_type::<LineError>())?;
    m.add("ArgumentError", py.get_type::<ArgumentError>())?;
    m.add(
        "InfeasibleActionError",
        py.get_type::<InfeasibleActionError>(),
    )?;
    m.add("PolicyError", py.get_type::<PolicyError>())?;
    m.add("TrainError", py.get_type::<TrainError>())?;
    m.add("EventBudgetError", py.get_type::<EventBudgetError>())?;
    m.add("TrainingCancelled", py.get_type::<TrainingCancelled>())?;
    m.add("__version__", fmsched::VERSION)?;
    Ok(())
}
