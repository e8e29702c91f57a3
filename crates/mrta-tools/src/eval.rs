//! Running a method (a policy, or a solver's plans) over a set of instances and summarising the
//! success rates: what `mrta eval` and `mrta replay` print.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::Serialize;

use mrta_core::map::DistanceCache;
use mrta_core::problem::{Instance, InstanceError, load_instance};
use mrta_core::sim::Schedule;

/// Median, quartiles (linear interpolation, as numpy's default), mean, min and max.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Summary {
    pub median: f64,
    pub q1: f64,
    pub q3: f64,
    pub mean: f64,
    pub min: f64,
    pub max: f64,
}

impl Summary {
    /// `None` for an empty slice.
    ///
    /// ```
    /// let s = mrta_tools::eval::Summary::of(&[1.0, 2.0, 3.0, 4.0]).unwrap();
    /// assert_eq!((s.q1, s.median, s.q3, s.mean), (1.75, 2.5, 3.25, 2.5));
    /// ```
    pub fn of(values: &[f64]) -> Option<Self> {
        if values.is_empty() {
            return None;
        }
        let mut v = values.to_vec();
        v.sort_by(f64::total_cmp);
        let q = |p: f64| {
            let pos = p * (v.len() - 1) as f64;
            let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
            v[lo] + (v[hi] - v[lo]) * (pos - lo as f64)
        };
        Some(Self {
            median: q(0.5),
            q1: q(0.25),
            q3: q(0.75),
            mean: v.iter().sum::<f64>() / v.len() as f64,
            min: v[0],
            max: v[v.len() - 1],
        })
    }
}

/// The instance files of a set: `*.json` in `dir`, sorted by name.
pub fn instance_files(dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "json") && p.is_file())
        .collect();
    files.sort();
    Ok(files)
}

/// What `mrta eval` and `mrta replay` print: one method over one instance set.
#[derive(Debug, Clone, Serialize)]
pub struct EvalSummary {
    pub policy: String,
    pub dir: String,
    pub instances: usize,
    pub success_rate: Summary,
    pub weighted_success_rate: Summary,
    pub reward: Summary,
    pub decisions_per_second: f64,
}

/// Where [`evaluate_set`] also writes, and the memory of its distance-field cache.
#[derive(Debug, Clone, Copy)]
pub struct SetOutputs<'a> {
    /// One CSV row per instance.
    pub csv: Option<&'a Path>,
    /// Every schedule, one JSON object per line, in file order.
    pub schedules: Option<&'a Path>,
    pub cache_mb: u64,
}

/// Why a set could not be evaluated; `E` is the solver's own error.
#[derive(Debug, thiserror::Error)]
pub enum EvalError<E: std::fmt::Display> {
    #[error("{dir}: cannot read folder: {source}")]
    Folder { dir: PathBuf, source: std::io::Error },
    #[error("{dir}: no instance .json files")]
    Empty { dir: PathBuf },
    #[error(transparent)]
    Instance(#[from] InstanceError),
    #[error("{file}: cannot write: {source}")]
    Output { file: PathBuf, source: std::io::Error },
    /// The solver broke the rules: not the input's fault.
    #[error("{file}: schedule failed validation: {message}")]
    Schedule { file: PathBuf, message: String },
    #[error("{0}")]
    Solve(E),
}

/// Runs `solve` on every instance of `dir` (with its index and file), validates each schedule,
/// writes the outputs asked for, and summarises; `step` is called after each instance.
pub fn evaluate_set<E: std::fmt::Display>(
    dir: &Path,
    label: &str,
    out: SetOutputs<'_>,
    step: &dyn Fn(),
    mut solve: impl FnMut(usize, &Path, &Instance) -> Result<Schedule, E>,
) -> Result<EvalSummary, EvalError<E>> {
    let files = instance_files(dir).map_err(|source| EvalError::Folder { dir: dir.to_path_buf(), source })?;
    if files.is_empty() {
        return Err(EvalError::Empty { dir: dir.to_path_buf() });
    }
    let create = |file: &Path| {
        let f = std::fs::File::create(file)
            .map_err(|source| EvalError::Output { file: file.to_path_buf(), source })?;
        Ok::<_, EvalError<E>>((file.to_path_buf(), std::io::BufWriter::new(f)))
    };
    let mut csv_out = out.csv.map(create).transpose()?;
    let mut schedules_out = out.schedules.map(create).transpose()?;
    let written = |file: &Path, r: std::io::Result<()>| {
        r.map_err(|source| EvalError::Output { file: file.to_path_buf(), source })
    };
    if let Some((file, w)) = csv_out.as_mut() {
        written(
            file,
            writeln!(w, "instance,tasks,success,success_rate,weighted_success_rate,reward,unassigned,ms"),
        )?;
    }
    let cache = DistanceCache::new(out.cache_mb << 20);
    let (mut rates, mut weighted, mut rewards) = (Vec::new(), Vec::new(), Vec::new());
    let (mut decisions, mut solve_time) = (0usize, 0.0f64);
    for (i, file) in files.iter().enumerate() {
        let instance = load_instance(file, &cache)?;
        let start = Instant::now();
        let schedule = solve(i, file, &instance).map_err(EvalError::Solve)?;
        let secs = start.elapsed().as_secs_f64();
        schedule
            .validate(&instance)
            .map_err(|e| EvalError::Schedule { file: file.clone(), message: e.to_string() })?;
        decisions += schedule.robots.iter().map(|r| r.visits.len()).sum::<usize>();
        solve_time += secs;
        if let Some((out, w)) = csv_out.as_mut() {
            let name = file.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            let row = writeln!(
                w,
                "{name},{},{},{},{},{},{},{:.3}",
                schedule.tasks,
                schedule.success,
                schedule.success_rate,
                schedule.weighted_success_rate,
                schedule.reward,
                schedule.unassigned.len(),
                secs * 1e3
            );
            written(out, row)?;
        }
        if let Some((out, w)) = schedules_out.as_mut() {
            let line = serde_json::to_writer(&mut *w, &schedule).map_err(std::io::Error::from);
            written(out, line.and_then(|()| writeln!(w)))?;
        }
        rates.push(schedule.success_rate);
        weighted.push(schedule.weighted_success_rate);
        rewards.push(schedule.reward);
        step();
    }
    for (file, w) in csv_out.iter_mut().chain(schedules_out.iter_mut()) {
        written(file, w.flush())?;
    }
    // there is at least one instance, so both are Some
    let of = |v: &[f64]| Summary::of(v).ok_or_else(|| EvalError::Empty { dir: dir.to_path_buf() });
    Ok(EvalSummary {
        policy: label.to_string(),
        dir: dir.display().to_string(),
        instances: files.len(),
        success_rate: of(&rates)?,
        weighted_success_rate: of(&weighted)?,
        reward: of(&rewards)?,
        decisions_per_second: decisions as f64 / solve_time.max(1e-12),
    })
}
