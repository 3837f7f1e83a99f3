//! `suture export`: recordings to training data.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};
use suture_recordings::export::{
    ExportOptions, Format, Mapping, Progress, Resample, SegmentSpec, expand_inputs, export,
};
use suture_recordings::lerobot::{ActionSpace, Version};

/// Export arguments.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Input files, directories (searched for *.mcap) or globs.
    #[arg(required = true)]
    inputs: Vec<String>,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
    /// parquet | npz | csv | lerobot.
    #[arg(long)]
    format: String,
    /// With --format lerobot: the LeRobot codebase version, 3.0 (default) or 2.1.
    #[arg(long, value_name = "2.1|3.0")]
    lerobot_version: Option<String>,
    /// With --format lerobot: what `action` holds, joint (the next frame's joints and jaw,
    /// default) or tip (the next frame's tip pose and jaw).
    #[arg(long, value_name = "joint|tip")]
    action: Option<String>,
    /// Resample to this rate (Hz).
    #[arg(long, conflicts_with = "length")]
    rate: Option<f64>,
    /// Resample to exactly N frames per episode (time-normalised).
    #[arg(long)]
    length: Option<usize>,
    /// Keep only this primitive.
    #[arg(long)]
    primitive: Option<String>,
    /// Keep only this arm (with --map: the arm name given to the mapped data).
    #[arg(long)]
    arm: Option<String>,
    /// Keep only this stitch index.
    #[arg(long)]
    stitch: Option<i64>,
    /// Keep only episodes starting in T0..T1 (seconds from the start of each file).
    #[arg(long)]
    time: Option<String>,
    /// NAME=/topic.field (NAME: q, dq, tau, tip, flange, wrench_estimated, wrench_sensor, jaw).
    #[arg(long = "map")]
    maps: Vec<String>,
    /// A TOML mapping file (`q = "/joint_states.position"` ...).
    #[arg(long)]
    map_file: Option<PathBuf>,
    /// PRIMITIVE:T0..T1, a manual segment (seconds from the start of each file).
    #[arg(long = "segment")]
    segments: Vec<String>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

/// Runs an export.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let mut format = Format::parse(&args.format).with_context(|| {
        format!(
            "--format '{}' is not one of parquet, npz, csv, lerobot",
            args.format
        )
    })?;
    match &mut format {
        Format::Lerobot(lo) => {
            if let Some(v) = &args.lerobot_version {
                lo.version = Version::parse(v)?;
            }
            if let Some(a) = &args.action {
                lo.action = ActionSpace::parse(a)?;
            }
        }
        _ if args.lerobot_version.is_some() || args.action.is_some() => {
            bail!("--lerobot-version and --action apply to --format lerobot only")
        }
        _ => {}
    }
    let resample = match (args.rate, args.length) {
        (Some(hz), _) if !(hz > 0.0 && hz.is_finite()) => {
            bail!("--rate must be a positive number of Hz, got {hz}")
        }
        (Some(hz), _) => Resample::Rate { hz },
        (None, Some(n)) if n < 2 => bail!("--length must be at least 2, got {n}"),
        (None, Some(n)) => Resample::Length { n },
        (None, None) => Resample::None,
    };
    let mut maps = Vec::new();
    if let Some(f) = &args.map_file {
        let text = std::fs::read_to_string(f)
            .with_context(|| format!("reading mapping file {}", f.display()))?;
        maps.extend(Mapping::parse_toml(&text, &f.display().to_string())?);
    }
    for m in &args.maps {
        maps.push(Mapping::parse(m)?);
    }
    let segments = args
        .segments
        .iter()
        .map(|s| SegmentSpec::parse(s))
        .collect::<Result<Vec<_>, _>>()?;
    let time_range = match &args.time {
        None => None,
        Some(t) => {
            let (a, b) = t
                .split_once("..")
                .with_context(|| format!("--time '{t}': expected T0..T1"))?;
            Some((
                a.trim()
                    .parse::<f64>()
                    .with_context(|| format!("--time '{t}': T0 is not a number"))?,
                b.trim()
                    .parse::<f64>()
                    .with_context(|| format!("--time '{t}': T1 is not a number"))?,
            ))
        }
    };
    let inputs = expand_inputs(&args.inputs)?;
    let opts = ExportOptions {
        inputs,
        out_dir: args.out.clone(),
        format,
        resample,
        primitive: args.primitive,
        arm: args.arm,
        stitch: args.stitch,
        time_range,
        maps,
        segments,
        software_version: env!("CARGO_PKG_VERSION").to_string(),
    };
    let show = !args.quiet && std::io::stderr().is_terminal();
    let started = std::time::Instant::now();
    let mut bar = |p: Progress| {
        if show {
            let frac = if p.total > 0 {
                p.done as f64 / p.total as f64
            } else {
                1.0
            };
            let filled = (frac * 30.0) as usize;
            eprint!(
                "\r[{}{}] {:5.1}%  {:.1} MB",
                "#".repeat(filled),
                " ".repeat(30 - filled.min(30)),
                frac * 100.0,
                p.done as f64 / 1e6
            );
        }
    };
    let report = export(&opts, &mut bar)?;
    if show {
        eprintln!();
    }
    if !args.quiet {
        let secs = started.elapsed().as_secs_f64();
        eprintln!(
            "exported {} episodes ({} frames) to {} in {:.2} s ({:.1} MB/s); dropped {} aborted, {} filtered out, {} undecodable messages",
            report.episodes.len(),
            report.frames,
            args.out.display(),
            secs,
            report.input_bytes as f64 / 1e6 / secs.max(1e-9),
            report.dropped_aborted,
            report.filtered_out,
            report.skipped_messages
        );
    }
    Ok(ExitCode::SUCCESS)
}
