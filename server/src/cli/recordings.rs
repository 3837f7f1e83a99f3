//! `suture recordings inspect|echo|recover`.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use suture_recordings::{
    Inspection, MessageRef, ReadOptions, Visitor, inspect, read_file, recover,
};

/// Recording subcommands.
#[derive(Debug, clap::Subcommand)]
pub enum Command {
    /// Topics, types, counts, duration, rates, segments and metadata of MCAP files.
    Inspect {
        /// MCAP files.
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Print the decoded messages of one topic (one JSON object per line).
    Echo {
        /// MCAP file.
        file: PathBuf,
        /// Topic to print.
        #[arg(long)]
        topic: String,
        /// Stop after this many messages.
        #[arg(long)]
        limit: Option<u64>,
    },
    /// Rewrite a damaged recording (e.g. after kill -9) as a valid, indexed file.
    Recover {
        /// Damaged MCAP file.
        file: PathBuf,
        /// Output file.
        #[arg(long)]
        out: PathBuf,
    },
}

/// Runs a recordings subcommand.
pub fn run(cmd: Command) -> anyhow::Result<ExitCode> {
    match cmd {
        Command::Inspect { files, json } => {
            let mut all = Vec::new();
            for f in &files {
                let ins = inspect(f).with_context(|| format!("inspecting {}", f.display()))?;
                if let Some(err) = &ins.read.error {
                    eprintln!(
                        "warning: {}: read stopped at byte {} of {}: {err}",
                        f.display(),
                        ins.read.bytes_read,
                        ins.read.file_size
                    );
                }
                all.push((f, ins));
            }
            if json {
                let values: Vec<serde_json::Value> =
                    all.iter().map(|(f, i)| inspection_json(f, i)).collect();
                let out = if values.len() == 1 {
                    values[0].clone()
                } else {
                    serde_json::Value::Array(values)
                };
                println!("{}", serde_json::to_string_pretty(&out)?);
            } else {
                for (f, ins) in &all {
                    print_table(f, ins);
                }
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Echo { file, topic, limit } => {
            let mut v = Echo {
                topic,
                limit,
                printed: 0,
                out: std::io::stdout().lock(),
                skipped: 0,
                stopped: false,
            };
            let report = read_file(&file, &ReadOptions::default(), &mut v);
            if v.stopped {
                return Ok(ExitCode::SUCCESS);
            }
            let report = report.with_context(|| format!("reading {}", file.display()))?;
            if let Some(err) = &report.error {
                eprintln!(
                    "warning: {}: read stopped at byte {}: {err}",
                    file.display(),
                    report.bytes_read
                );
            }
            if v.printed == 0 && v.skipped == 0 {
                eprintln!("no messages on topic {} in {}", v.topic, file.display());
            }
            if v.skipped > 0 {
                eprintln!("{} messages on {} could not be decoded", v.skipped, v.topic);
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Recover { file, out } => {
            let rep =
                recover(&file, &out).with_context(|| format!("recovering {}", file.display()))?;
            eprintln!(
                "recovered {} messages, {} attachments, {} metadata records from {} (read {} of {} bytes{}) into {}",
                rep.messages,
                rep.attachments,
                rep.metadata,
                file.display(),
                rep.read.bytes_read,
                rep.read.file_size,
                rep.read
                    .error
                    .as_deref()
                    .map(|e| format!("; stopped: {e}"))
                    .unwrap_or_default(),
                out.display()
            );
            Ok(ExitCode::SUCCESS)
        }
    }
}

const STOP: &str = "echo limit reached";

struct Echo<W: Write> {
    topic: String,
    limit: Option<u64>,
    printed: u64,
    skipped: u64,
    out: W,
    stopped: bool,
}

impl<W: Write> Visitor for Echo<W> {
    fn message(&mut self, m: &MessageRef<'_>) -> suture_recordings::Result<()> {
        if m.channel.topic != self.topic {
            return Ok(());
        }
        if self.limit.is_some_and(|l| self.printed >= l) {
            self.stopped = true;
            return Err(suture_recordings::Error::BadArgument {
                what: "echo",
                value: String::new(),
                reason: STOP.into(),
            });
        }
        match m.channel.decode(m.data) {
            Ok(v) => {
                let line = serde_json::json!({"log_time": m.log_time, "sequence": m.sequence, "message": v.to_json()});
                // A closed pipe (`| head`) just ends the output.
                let _ = writeln!(self.out, "{line}");
                self.printed += 1;
            }
            Err(_) => self.skipped += 1,
        }
        Ok(())
    }
}

fn inspection_json(file: &std::path::Path, ins: &Inspection) -> serde_json::Value {
    serde_json::json!({
        "file": file.display().to_string(),
        "topics": ins.topics.iter().map(|t| serde_json::json!({
            "topic": t.topic, "type": t.type_name, "encoding": t.encoding, "count": t.count,
            "rate_hz": t.rate_hz, "skipped": t.skipped, "skip_reason": t.skip_reason,
        })).collect::<Vec<_>>(),
        "duration_s": ins.duration_s,
        "segments": ins.segments.iter().map(|s| serde_json::json!({
            "primitive": s.primitive, "arm": s.arm, "stitch": s.stitch, "start_s": s.start_s, "end_s": s.end_s,
        })).collect::<Vec<_>>(),
        "aborted_segments": ins.aborted_segments,
        "skipped": ins.skipped,
        "metadata": ins.metadata,
        "attachments": ins.attachments,
        "profile": ins.read.profile,
        "mode": ins.read.mode,
        "complete": ins.read.complete,
        "error": ins.read.error,
        "bytes_read": ins.read.bytes_read,
    })
}

fn print_table(file: &std::path::Path, ins: &Inspection) {
    println!("{}", file.display());
    println!(
        "  profile {:?}, {} read, duration {:.3} s, {} messages, {} skipped{}",
        ins.read.profile,
        match ins.read.mode {
            suture_recordings::ReadMode::Indexed => "indexed",
            suture_recordings::ReadMode::Linear => "linear",
        },
        ins.duration_s,
        ins.read.messages,
        ins.skipped,
        if ins.read.complete {
            ""
        } else {
            " (INCOMPLETE)"
        }
    );
    let w = ins
        .topics
        .iter()
        .map(|t| t.topic.len())
        .max()
        .unwrap_or(5)
        .max(5);
    let tw = ins
        .topics
        .iter()
        .map(|t| t.type_name.len())
        .max()
        .unwrap_or(4)
        .max(4);
    println!(
        "  {:<w$}  {:<tw$}  {:<8}  {:>9}  {:>9}",
        "topic", "type", "encoding", "count", "rate Hz"
    );
    for t in &ins.topics {
        println!(
            "  {:<w$}  {:<tw$}  {:<8}  {:>9}  {:>9.1}{}",
            t.topic,
            t.type_name,
            t.encoding,
            t.count,
            t.rate_hz,
            t.skip_reason
                .as_deref()
                .map(|r| format!("  (skipped: {r})"))
                .unwrap_or_default()
        );
    }
    if !ins.segments.is_empty() {
        println!("  segments ({} aborted):", ins.aborted_segments);
        for s in &ins.segments {
            println!(
                "    {:>8.3}..{:<8.3} s  {:<10} {:<9} stitch {}",
                s.start_s, s.end_s, s.primitive, s.arm, s.stitch
            );
        }
    }
    for m in &ins.metadata {
        println!("  metadata {}: {:?}", m.name, m.metadata);
    }
    for a in &ins.attachments {
        println!(
            "  attachment {} ({}, {} bytes)",
            a.name, a.media_type, a.size
        );
    }
}
