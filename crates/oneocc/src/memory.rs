//! Memory figures for `predict --timings` and `bench`: the process's peak resident set and
//! the network's buffers ([`model::Workspace`]).

use model::Workspace;

/// The peak resident set size of this process in bytes (Linux `VmHWM` of
/// `/proc/self/status`); `None` where the kernel does not report it.
pub fn peak_resident_bytes() -> Option<u64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    parse_vm_hwm(&status)
}

/// `VmHWM:   123456 kB` -> bytes.
fn parse_vm_hwm(status: &str) -> Option<u64> {
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let mut words = line["VmHWM:".len()..].split_whitespace();
    let kib: u64 = words.next()?.parse().ok()?;
    (words.next()? == "kB").then_some(kib * 1024)
}

/// The memory report printed after the stage timings: the network's buffers and the
/// process's peak resident set.
pub fn report(workspace: &Workspace) -> String {
    let peak = peak_resident_bytes().map_or_else(
        || "not reported by this system".to_string(),
        |b| format!("{:.1} MiB", b as f64 / (1024.0 * 1024.0)),
    );
    format!("{workspace}\npeak resident memory (process): {peak}")
}

/// The memory figures as JSON: bytes of each part of the workspace and the peak resident set.
pub fn json(workspace: &Workspace) -> serde_json::Value {
    serde_json::json!({
        "constants_bytes": workspace.constants,
        "activations_bytes": workspace.activations,
        "written_bytes": {
            "enc2d": workspace.enc2d, "lift2cart": workspace.lift2cart,
            "cart2polar": workspace.cart2polar, "decoder3d": workspace.decoder3d,
        },
        "peak_resident_bytes": peak_resident_bytes(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_the_high_water_mark_of_a_status_file() {
        let status = "Name:\toneocc\nVmPeak:\t  999 kB\nVmHWM:\t   20480 kB\nVmRSS:\t 10 kB\n";
        assert_eq!(parse_vm_hwm(status), Some(20 * 1024 * 1024));
        assert_eq!(parse_vm_hwm("VmHWM: 12 MB\n"), None);
        assert_eq!(parse_vm_hwm("VmRSS: 12 kB\n"), None);
        assert_eq!(parse_vm_hwm("VmHWM: x kB\n"), None);
    }

    #[test]
    fn this_process_has_a_peak_above_what_it_holds() {
        // A 64 MiB buffer touched page by page raises the high-water mark past 64 MiB.
        let v = vec![1u8; 64 << 20];
        let peak = peak_resident_bytes().expect("Linux reports VmHWM");
        assert!(v.iter().step_by(4096).all(|&b| b == 1));
        assert!(peak >= 64 << 20, "{peak}");
    }
}
