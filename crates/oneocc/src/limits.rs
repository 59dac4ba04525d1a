//! Ceilings on the sizes a command line may ask for, checked before anything is allocated:
//! each refusal is one line naming the flag, the value and the limit. Grids are bounded by
//! `voxel::MAX_VOXELS` (`CartesianGrid::new`) and model configs by `model::limits`.

use anyhow::{Result, bail};

/// An image side, pixels (`unwarp --width/--height`, `sim --size/--raw`).
pub const IMAGE_SIDE: u32 = 16384;
/// Frames of one sequence (`sim --frames`, `demo --frames`): 10^5 frames is 2.8 hours at 10 Hz.
pub const FRAMES: usize = 100_000;
/// Sequences of one dataset (`sim --sequences`).
pub const SEQUENCES: usize = 10_000;
/// Frames of one dataset, sequences x frames (`sim`).
pub const DATASET_FRAMES: usize = 1_000_000;
/// LiDAR rays per scan (`sim --lidar-points`); a real 128-beam spinning LiDAR makes about 2.6
/// million points a turn.
pub const LIDAR_POINTS: usize = 10_000_000;
/// Simulation tick rates, Hz (`sim --tick-rate`).
pub const TICK_RATE_HZ: [f64; 2] = [0.1, 1000.0];

/// `value <= max`, else "`flag` VALUE exceeds the limit MAX".
pub fn at_most<T: PartialOrd + std::fmt::Display>(flag: &str, value: T, max: T) -> Result<()> {
    if value > max {
        bail!("{flag} {value} exceeds the limit {max}");
    }
    Ok(())
}

/// Tokens longer than this many bytes are shortened in error lines ([`shorten`]).
pub const ECHO_BYTES: usize = 40;

/// `token` for an error line: itself, or its first characters and its length when it is
/// longer than [`ECHO_BYTES`], so a 10 MB token does not make a 10 MB error line.
pub fn shorten(token: &str) -> String {
    if token.len() <= ECHO_BYTES {
        return format!("{token:?}");
    }
    let cut = (0..=32)
        .rev()
        .find(|&i| token.is_char_boundary(i))
        .unwrap_or(0);
    format!("{:?}... ({} bytes)", &token[..cut], token.len())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn long_tokens_are_shortened_at_a_character_boundary() {
        assert_eq!(shorten("1.5x"), "\"1.5x\"");
        let long = "7".repeat(10_000_000);
        assert_eq!(
            shorten(&long),
            format!("\"{}\"... (10000000 bytes)", "7".repeat(32))
        );
        let wide = "\u{e9}".repeat(30); // two bytes each: the cut falls between characters
        assert_eq!(
            shorten(&wide),
            format!("\"{}\"... (60 bytes)", "\u{e9}".repeat(16))
        );
    }

    #[test]
    fn at_most_names_the_flag_the_value_and_the_limit() {
        assert!(at_most("--frames", 5usize, 5).is_ok());
        assert_eq!(
            at_most("--frames", 6usize, 5).unwrap_err().to_string(),
            "--frames 6 exceeds the limit 5"
        );
    }
}
