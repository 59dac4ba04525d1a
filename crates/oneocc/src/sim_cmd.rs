//! `oneocc sim`: simulate a synthetic H3O or QuadOcc dataset (README, "Synthetic datasets").

use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::{Args, ValueEnum};
use sim::dataset::Staged;
use sim::pcd::PcdEncoding;
use sim::sequence::{SimOptions, sequence_seed, write_h3o_sequence, write_quadocc_sequence};
use sim::{LookChoices, Preset, SceneConfig, TimeOfDay, Weather, World};

use crate::progress::Progress;

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum PresetArg {
    /// Human360Occ layout: ER RGB, depth, semantics, ground_truth JSON per frame.
    H3o,
    /// QuadOcc layout: PAL annulus, its unwrap, semantics + confidence, LiDAR PCD.
    Quadocc,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum PcdArg {
    /// Text records.
    Ascii,
    /// Packed little-endian records.
    Binary,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum TimeArg {
    /// High sun.
    Day,
    /// Low warm sun.
    Dusk,
    /// Street lights and lit windows.
    Night,
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum WeatherArg {
    /// Clear air.
    Clear,
    /// Exponential fog.
    Fog,
    /// Rain streaks, wet and darker surfaces.
    Rain,
}

#[derive(Args, Debug)]
pub struct SimArgs {
    /// Output dataset root (created if missing). It must be empty (with `--shard`: hold
    /// nothing but other shards' sequence folders) unless `--force`.
    #[arg(long)]
    out: PathBuf,
    /// Clear what is in `--out` first (with `--shard`: everything but other shards'
    /// sequence folders).
    #[arg(long)]
    force: bool,
    /// Dataset layout and sensor rig.
    #[arg(long, value_enum)]
    preset: PresetArg,
    /// Number of sequences.
    #[arg(long, default_value_t = 1)]
    sequences: usize,
    /// Frames per sequence.
    #[arg(long, default_value_t = 50)]
    frames: usize,
    /// Dataset seed (each sequence derives its own).
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Write only shard I of N (zero-based): the sequences k with k mod N = I, each exactly as
    /// the unsharded run writes it, so N machines together write the whole dataset.
    #[arg(long, value_parser = parse_shard, value_name = "I/N")]
    shard: Option<[usize; 2]>,
    /// ER image size WxH (default 1024x512 for h3o, the 1440x240 unwrap for quadocc).
    #[arg(long, value_parser = parse_size)]
    size: Option<[u32; 2]>,
    /// QuadOcc raw annulus side, pixels.
    #[arg(long, default_value_t = 1024)]
    raw: u32,
    /// QuadOcc LiDAR rays per scan.
    #[arg(long, default_value_t = 20_000)]
    lidar_points: usize,
    /// QuadOcc LiDAR PCD encoding.
    #[arg(long, value_enum, default_value = "binary")]
    pcd: PcdArg,
    /// Simulation tick rate, Hz.
    #[arg(long, default_value_t = 10.0)]
    tick_rate: f64,
    /// Leave out moving vehicles and people.
    #[arg(long)]
    no_moving: bool,
    /// Leave out parked vehicles and standing people.
    #[arg(long)]
    no_parked: bool,
    /// Times of day a sequence's look may take, comma list (default all); drawn from the seed
    /// with the preset's quotas over the listed values.
    #[arg(long, value_enum, value_delimiter = ',')]
    time: Vec<TimeArg>,
    /// Weathers a sequence's look may take, comma list (default all); drawn like `--time`
    /// (QuadOcc's quota is all clear, so fog and rain without clear are drawn evenly).
    #[arg(long, value_enum, value_delimiter = ',')]
    weather: Vec<WeatherArg>,
}

/// The looks `--time` and `--weather` allow (an empty list allows every value).
fn look_choices(args: &SimArgs) -> LookChoices {
    let times = chosen(&args.time, &TimeOfDay::ALL, |t| match t {
        TimeArg::Day => TimeOfDay::Day,
        TimeArg::Dusk => TimeOfDay::Dusk,
        TimeArg::Night => TimeOfDay::Night,
    });
    let weathers = chosen(&args.weather, &Weather::ALL, |w| match w {
        WeatherArg::Clear => Weather::Clear,
        WeatherArg::Fog => Weather::Fog,
        WeatherArg::Rain => Weather::Rain,
    });
    LookChoices::new(&times, &weathers).expect("both lists are non-empty")
}

/// The values a flag's list names, through `of`; every value in `all` when it names none.
fn chosen<A, T: Clone>(named: &[A], all: &[T], of: impl Fn(&A) -> T) -> Vec<T> {
    if named.is_empty() {
        all.to_vec()
    } else {
        named.iter().map(of).collect()
    }
}

fn parse_shard(text: &str) -> Result<[usize; 2], String> {
    let bad = || format!("{text:?} is not I/N with integers 0 <= I < N");
    let (i, n) = text.split_once('/').ok_or_else(bad)?;
    let (i, n): (usize, usize) = (i.parse().map_err(|_| bad())?, n.parse().map_err(|_| bad())?);
    if i >= n {
        return Err(bad());
    }
    Ok([i, n])
}

fn parse_size(text: &str) -> Result<[u32; 2], String> {
    let bad = || format!("{text:?} is not WxH with positive integers");
    let (w, h) = text.split_once('x').ok_or_else(bad)?;
    let (w, h): (u32, u32) = (w.parse().map_err(|_| bad())?, h.parse().map_err(|_| bad())?);
    if w == 0 || h == 0 {
        return Err(bad());
    }
    Ok([w, h])
}

/// The sequence folder of sequence `k` under the dataset root `out`.
fn sequence_dir(out: &Path, preset: Preset, k: usize) -> PathBuf {
    match preset {
        Preset::H3o => out.join(format!("seq_{k:04}")),
        Preset::QuadOcc => out.join("sequences").join(format!("{k:02}")),
    }
}

/// What in `out` stands in this run's way: every entry, except the sequence folders of other
/// shards when this run writes shard `[i, n]` (for QuadOcc, under `sequences/`).
fn entries_in_the_way(out: &Path, preset: Preset, [i, n]: [usize; 2]) -> Result<Vec<PathBuf>> {
    let list = |dir: &Path| -> Result<Vec<PathBuf>> {
        match std::fs::read_dir(dir) {
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(Vec::new()),
            Err(e) => Err(e).with_context(|| format!("{}: cannot list", dir.display())),
            Ok(entries) => {
                let mut paths = entries
                    .map(|e| e.map(|e| e.path()))
                    .collect::<std::io::Result<Vec<_>>>()
                    .with_context(|| format!("{}: cannot list", dir.display()))?;
                paths.sort();
                Ok(paths)
            }
        }
    };
    let other_shard = |path: &Path, prefix: &str| {
        let name = path.file_name().and_then(|n| n.to_str()).unwrap_or("");
        let index = name
            .strip_prefix(prefix)
            .and_then(|d| d.parse::<usize>().ok());
        n > 1 && path.is_dir() && index.is_some_and(|k| k % n != i)
    };
    let mut in_the_way = Vec::new();
    for path in list(out)? {
        match preset {
            Preset::H3o if other_shard(&path, "seq_") => {}
            Preset::QuadOcc if n > 1 && path.is_dir() && path.ends_with("sequences") => {
                in_the_way.extend(list(&path)?.into_iter().filter(|p| !other_shard(p, "")));
            }
            _ => in_the_way.push(path),
        }
    }
    Ok(in_the_way)
}

/// Refuses an output root that holds anything in this run's way, or clears it with `--force`.
fn prepare_output(args: &SimArgs, preset: Preset, shard: [usize; 2]) -> Result<()> {
    let in_the_way = entries_in_the_way(&args.out, preset, shard)?;
    let Some(first) = in_the_way.first() else {
        return Ok(());
    };
    if !args.force {
        bail!(
            "{}: not empty ({} entries in the way, first {}); sim writes a dataset into an empty folder, --force clears it first",
            args.out.display(),
            in_the_way.len(),
            first.display()
        );
    }
    for path in &in_the_way {
        let removed = if path.is_dir() && !path.is_symlink() {
            std::fs::remove_dir_all(path)
        } else {
            std::fs::remove_file(path)
        };
        removed.with_context(|| format!("{}: cannot remove (--force)", path.display()))?;
    }
    Ok(())
}

pub fn run(args: &SimArgs) -> Result<()> {
    use crate::limits::{self, at_most};
    if args.frames == 0 || args.sequences == 0 {
        bail!("--frames and --sequences must be positive");
    }
    at_most("--frames", args.frames, limits::FRAMES)?;
    at_most("--sequences", args.sequences, limits::SEQUENCES)?;
    at_most(
        "--sequences x --frames",
        args.sequences * args.frames,
        limits::DATASET_FRAMES,
    )?;
    let [slow, fast] = limits::TICK_RATE_HZ;
    if !(slow..=fast).contains(&args.tick_rate) {
        bail!(
            "--tick-rate {:?} is outside [{slow}, {fast}] Hz",
            args.tick_rate
        );
    }
    if let Some([w, h]) = args.size {
        at_most("--size width", w, limits::IMAGE_SIDE)?;
        at_most("--size height", h, limits::IMAGE_SIDE)?;
    }
    at_most("--raw", args.raw, limits::IMAGE_SIDE)?;
    at_most("--lidar-points", args.lidar_points, limits::LIDAR_POINTS)?;
    if args.raw < 16 {
        bail!("--raw {} is too small (at least 16 pixels)", args.raw);
    }
    let preset = match args.preset {
        PresetArg::H3o => Preset::H3o,
        PresetArg::Quadocc => Preset::QuadOcc,
    };
    let mut opts = SimOptions::new(preset, args.frames);
    if let Some(size) = args.size {
        opts.size = size;
    }
    opts.raw_size = args.raw;
    opts.tick_rate = args.tick_rate;
    opts.lidar.points = args.lidar_points;
    opts.pcd = match args.pcd {
        PcdArg::Ascii => PcdEncoding::Ascii,
        PcdArg::Binary => PcdEncoding::Binary,
    };
    let [shard, shards] = args.shard.unwrap_or([0, 1]);
    prepare_output(args, preset, [shard, shards])?;
    // Every file is staged and lands at the end: a failed run leaves `--out` as it was.
    let staged = Staged::new();
    staged
        .create_dir_all(&args.out)
        .with_context(|| format!("{}: cannot create folder", args.out.display()))?;
    let sequences: Vec<usize> = (shard..args.sequences).step_by(shards).collect();
    let start = Instant::now();
    let mut progress = Progress::new("sim", sequences.len() * args.frames);
    for &k in &sequences {
        let mut config = SceneConfig::new(preset, args.frames as f64 / args.tick_rate);
        config.moving_actors = !args.no_moving;
        config.parked_actors = !args.no_parked;
        config.look_choices = look_choices(args);
        let world = World::generate(sequence_seed(args.seed, k), &config);
        let mut tick = || progress.tick();
        let dir = sequence_dir(&args.out, preset, k);
        match preset {
            Preset::H3o => write_h3o_sequence(&staged, &dir, &world, k, &opts, &mut tick)?,
            Preset::QuadOcc => write_quadocc_sequence(&staged, &dir, &world, k, &opts, &mut tick)?,
        }
        eprintln!(
            "sequence {k}: scene {}, {} / {}, {} actors",
            world.scene_id,
            world.look.time.name(),
            world.look.weather.name(),
            world.actors.len()
        );
    }
    crate::io::commit(staged)?;
    let secs = start.elapsed().as_secs_f64();
    let frames = sequences.len() * args.frames;
    println!(
        "wrote {} {} sequence(s), {frames} frames of {}x{} into {} in {secs:.1} s ({:.2} frames/s including PNG/NPY encoding)",
        sequences.len(),
        preset.name(),
        opts.size[0],
        opts.size[1],
        args.out.display(),
        frames as f64 / secs
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;
    use std::path::Path;

    use clap::Parser;
    use serde_json::Value;

    use super::*;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        sim: SimArgs,
    }

    /// `oneocc sim` of two one-frame 32x16 H3O sequences of seed 7 into `out`, plus `extra`.
    fn sim(out: &Path, extra: &[&str]) {
        sim_n(out, "2", extra);
    }

    /// `sim` with `sequences` sequences.
    fn sim_n(out: &Path, sequences: &str, extra: &[&str]) {
        let mut argv = vec!["sim", "--out", out.to_str().unwrap(), "--preset", "h3o"];
        argv.extend([
            "--sequences",
            sequences,
            "--frames",
            "1",
            "--seed",
            "7",
            "--size",
            "32x16",
        ]);
        argv.extend(extra);
        run(&Cli::try_parse_from(argv).unwrap().sim).unwrap();
    }

    /// Every file under `dir`, relative path -> bytes.
    fn tree(dir: &Path) -> BTreeMap<String, Vec<u8>> {
        let mut out = BTreeMap::new();
        let mut stack = vec![dir.to_path_buf()];
        while let Some(d) = stack.pop() {
            for e in std::fs::read_dir(&d).unwrap() {
                let p = e.unwrap().path();
                if p.is_dir() {
                    stack.push(p);
                } else {
                    let rel = p.strip_prefix(dir).unwrap().display().to_string();
                    out.insert(rel, std::fs::read(&p).unwrap());
                }
            }
        }
        out
    }

    fn meta(dir: &Path, seq: usize) -> Value {
        let path = dir.join(format!("seq_{seq:04}/sequence_meta.json"));
        serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
    }

    #[test]
    fn time_and_weather_restrict_the_look_and_the_default_stays() {
        let root = std::env::temp_dir().join(format!("oneocc-sim-looks-{}", std::process::id()));
        let (fog, default, all) = (root.join("fog"), root.join("default"), root.join("all"));
        let _ = std::fs::remove_dir_all(&root);
        sim(&fog, &["--time", "night", "--weather", "fog"]);
        for seq in 0..2 {
            let m = meta(&fog, seq);
            assert_eq!(m["time_of_day"], "night");
            assert_eq!(m["weather"]["type"], "fog");
            let k = m["weather"]["fog_density"].as_f64().unwrap();
            assert!((0.02..0.06).contains(&k), "{k}");
        }
        // The default is the quota draw it always was (sequence 0 of seed 7: dusk, rain;
        // `sim::world` pins more), and listing every value is the default, byte for byte.
        sim(&default, &[]);
        let m = meta(&default, 0);
        assert_eq!(m["time_of_day"], "dusk");
        assert_eq!(m["weather"]["type"], "rain");
        assert_eq!(m["weather"]["rain_intensity"], 0.6067262454719955);
        sim(
            &all,
            &["--time", "day,dusk,night", "--weather", "rain,clear,fog"],
        );
        assert!(tree(&default) == tree(&all));
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn shards_together_are_the_unsharded_dataset_byte_for_byte() {
        let root = std::env::temp_dir().join(format!("oneocc-sim-shards-{}", std::process::id()));
        let (whole, parts) = (root.join("whole"), root.join("parts"));
        let _ = std::fs::remove_dir_all(&root);
        sim_n(&whole, "3", &[]);
        sim_n(&parts, "3", &["--shard", "1/2"]);
        let second = tree(&parts);
        assert!(
            second.keys().all(|k| k.starts_with("seq_0001")),
            "{:?}",
            second.keys()
        );
        sim_n(&parts, "3", &["--shard", "0/2"]);
        assert!(tree(&parts) == tree(&whole));
        for bad in ["2/2", "1", "a/2", "0/0"] {
            let argv = ["sim", "--out", "x", "--preset", "h3o", "--shard", bad];
            assert!(Cli::try_parse_from(argv).is_err(), "{bad}");
        }
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn a_folder_in_use_is_refused_untouched_and_force_clears_it() {
        let root = std::env::temp_dir().join(format!("oneocc-sim-force-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        sim_n(&root, "2", &[]);
        std::fs::write(root.join("notes.txt"), "mine").unwrap();
        let before = tree(&root);
        let argv = [
            "sim",
            "--out",
            root.to_str().unwrap(),
            "--preset",
            "h3o",
            "--sequences",
            "1",
            "--frames",
            "1",
            "--size",
            "32x16",
        ];
        let e = run(&Cli::try_parse_from(argv).unwrap().sim)
            .unwrap_err()
            .to_string();
        assert!(e.contains("not empty") && e.contains("--force"), "{e}");
        assert!(tree(&root) == before);
        // --force leaves exactly what the run writes: no stale sequence, no foreign file.
        sim_n(&root, "1", &["--force"]);
        let after = tree(&root);
        assert!(
            after.keys().all(|k| k.starts_with("seq_0000")),
            "{:?}",
            after.keys()
        );
        let fresh = root.with_extension("fresh");
        sim_n(&fresh, "1", &[]);
        assert!(tree(&fresh) == after);
        let _ = std::fs::remove_dir_all(&root);
        let _ = std::fs::remove_dir_all(&fresh);
    }

    #[test]
    fn a_shard_is_refused_only_by_its_own_sequences_and_foreign_files() {
        let root = std::env::temp_dir().join(format!("oneocc-sim-shardway-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        for (k, preset) in [(1, Preset::H3o), (3, Preset::QuadOcc), (2, Preset::QuadOcc)] {
            std::fs::create_dir_all(sequence_dir(&root, preset, k)).unwrap();
        }
        let way = |preset, shard| entries_in_the_way(&root, preset, shard).unwrap();
        // A QuadOcc `sequences/` folder is foreign to an H3O dataset.
        assert_eq!(way(Preset::H3o, [0, 2]), [root.join("sequences")]);
        assert_eq!(
            way(Preset::H3o, [1, 2]),
            [root.join("seq_0001"), root.join("sequences")]
        );
        assert_eq!(
            way(Preset::QuadOcc, [0, 2]),
            [root.join("seq_0001"), root.join("sequences/02")]
        );
        assert_eq!(way(Preset::H3o, [0, 1]).len(), 2);
        let _ = std::fs::remove_dir_all(&root);
    }

    #[test]
    fn looks_are_comma_lists_of_known_names() {
        let parse = |extra: &[&str]| {
            let argv = ["sim", "--out", "x", "--preset", "quadocc"];
            Cli::try_parse_from(argv.iter().chain(extra)).map(|c| look_choices(&c.sim))
        };
        assert_eq!(parse(&[]).unwrap(), LookChoices::ALL);
        let dusk = parse(&["--time", "dusk,day", "--weather", "clear"]).unwrap();
        assert!(dusk.allows_time(TimeOfDay::Dusk) && dusk.allows_time(TimeOfDay::Day));
        assert!(!dusk.allows_time(TimeOfDay::Night) && !dusk.allows_weather(Weather::Fog));
        assert!(parse(&["--time", "noon"]).is_err());
        assert!(parse(&["--weather", "fog,snow"]).is_err());
    }
}
