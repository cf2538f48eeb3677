//! `twinspect record --connect ADDR --out FILE.tlog [--duration-s S]`:
//! record every frame crossing the link, both ways, as a `.tlog` (8-byte
//! big-endian Unix µs, then the raw frame) that QGroundControl, MAVProxy,
//! pymavlink and `twinspect replay` read.
//!
//! The recording grows in `FILE.tlog.part` and is renamed to its name when
//! recording stops (Ctrl-C or the duration), so a `.tlog` is always whole;
//! after a crash the `.part` file keeps everything up to it.

use std::io::Write;
use std::path::PathBuf;
use std::time::Duration;

use anyhow::Context;
use clap::Args;

use super::connect::{ConnectArgs, runtime};
use crate::link::Link;

/// Arguments of `twinspect record`.
#[derive(Debug, Args)]
pub struct RecordArgs {
    #[command(flatten)]
    connect: ConnectArgs,
    /// The recording to write.
    #[arg(long, short)]
    out: PathBuf,
    /// Stop after this many seconds (default: until Ctrl-C).
    #[arg(long)]
    duration_s: Option<f64>,
}

pub fn run(args: &RecordArgs) -> anyhow::Result<()> {
    let part = PathBuf::from(format!("{}.part", args.out.display()));
    let file = std::fs::File::create(&part).with_context(|| format!("cannot create {}", part.display()))?;
    let mut writer = std::io::BufWriter::new(file);
    let frames = runtime()?.block_on(async {
        let link = Link::connect(args.connect.link_config()?).await?;
        let mut tap = link.tap();
        let stop = async {
            match args.duration_s {
                Some(s) => tokio::time::sleep(Duration::from_secs_f64(s)).await,
                None => {
                    let _ = tokio::signal::ctrl_c().await;
                }
            }
        };
        tokio::pin!(stop);
        let mut frames = 0u64;
        loop {
            tokio::select! {
                () = &mut stop => break,
                frame = tap.recv() => match frame {
                    Ok(frame) => {
                        writer.write_all(&frame.time_unix_us.to_be_bytes())?;
                        writer.write_all(&frame.bytes)?;
                        frames += 1;
                    }
                    Err(tokio::sync::broadcast::error::RecvError::Lagged(n)) => {
                        tracing::warn!("recording fell behind and lost {n} frames");
                    }
                    Err(tokio::sync::broadcast::error::RecvError::Closed) => break,
                },
            }
        }
        anyhow::Ok(frames)
    })?;
    writer.flush().with_context(|| format!("cannot write {}", part.display()))?;
    writer.get_ref().sync_all().with_context(|| format!("cannot write {}", part.display()))?;
    std::fs::rename(&part, &args.out)
        .with_context(|| format!("cannot rename {} to {}", part.display(), args.out.display()))?;
    println!("recorded {frames} frames to {}", args.out.display());
    Ok(())
}
