//! The process's own metrics, by the Prometheus client libraries' names (`process_*`), read
//! from `/proc` at scrape time; where there is no `/proc` (not Linux) they are left out.

use std::fmt::Write;

/// Clock ticks per second of `/proc`'s CPU times: USER_HZ, 100 on every Linux the kernel
/// exports to user space.
const TICKS: f64 = 100.0;

pub fn render(out: &mut String) {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else { return };
    // the fields after the command name, which is in parentheses and may hold spaces
    let fields: Vec<&str> =
        stat.rsplit_once(')').map(|(_, f)| f.split_whitespace().collect()).unwrap_or_default();
    // 0-based from the field after the name: utime 11, stime 12, starttime 19, vsize 20
    let field = |i: usize| fields.get(i).and_then(|v| v.parse::<f64>().ok());
    let mut metric = |name: &str, kind: &str, help: &str, v: Option<f64>| {
        if let Some(v) = v {
            let _ = writeln!(out, "# HELP {name} {help}\n# TYPE {name} {kind}\n{name} {v}");
        }
    };
    let cpu = field(11).zip(field(12)).map(|(u, s)| (u + s) / TICKS);
    metric("process_cpu_seconds_total", "counter", "User and system CPU time spent, in seconds.", cpu);
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let kib = |key: &str| {
        let line = status.lines().find(|l| l.starts_with(key))?;
        line.split_whitespace().nth(1)?.parse::<f64>().ok().map(|k| k * 1024.0)
    };
    metric("process_resident_memory_bytes", "gauge", "Resident memory size, in bytes.", kib("VmRSS:"));
    metric("process_virtual_memory_bytes", "gauge", "Virtual memory size, in bytes.", field(20));
    let boot = std::fs::read_to_string("/proc/stat").ok().and_then(|s| {
        s.lines().find_map(|l| l.strip_prefix("btime ")).and_then(|b| b.trim().parse::<f64>().ok())
    });
    let start = boot.zip(field(19)).map(|(boot, ticks)| boot + ticks / TICKS);
    metric(
        "process_start_time_seconds",
        "gauge",
        "Start time of the process since the Unix epoch, in seconds.",
        start,
    );
    let open = std::fs::read_dir("/proc/self/fd").ok().map(|d| d.count() as f64);
    metric("process_open_fds", "gauge", "Open file descriptors.", open);
    let limits = std::fs::read_to_string("/proc/self/limits").unwrap_or_default();
    let max = (limits.lines().find(|l| l.starts_with("Max open files")))
        .and_then(|l| l.split_whitespace().nth(3))
        .and_then(|v| v.parse::<f64>().ok());
    metric("process_max_fds", "gauge", "The most file descriptors the process may open.", max);
}
