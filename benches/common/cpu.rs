//! The CPU this process has used, for benches that report a cost per
//! query beside its latency.

/// CPU seconds this process has used (user + system, every thread), from
/// /proc: a per-query cost that other processes on the machine do not
/// inflate the way they inflate wall time (though a slower machine state
/// still raises it). NaN where /proc is missing.
pub fn cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the parenthesised command name; utime and stime are 14 and 15.
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<f64> = rest
        .split_whitespace()
        .filter_map(|v| v.parse().ok())
        .collect();
    // `rest` starts at field 3 (state, not a number), so field 14 is f[10].
    // Linux counts both in USER_HZ, 100 a second.
    f.get(10)
        .zip(f.get(11))
        .map_or(f64::NAN, |(u, s)| (u + s) / 100.0)
}
