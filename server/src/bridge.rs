//! The bridge from the control loop's bounded channels ([`suture_control::Outputs`]) into
//! tokio: the only place where the loop's outputs meet async code, so `suture-control` knows
//! no tokio and the loop never meets a waker lock.

use std::sync::Arc;
use std::sync::mpsc::{SyncSender, TryRecvError};
use std::time::{Duration, Instant};

use suture_control::{ARMS, ArmCues, LoopEvent, Outputs, Telemetry, arm_cues};

/// Moves the loop's outputs into tokio: the latest telemetry frame into a `watch`, every loop
/// event into an unbounded channel, retired trajectories to the allocator. A plain thread
/// (`suture-telemetry`) that polls every 2 ms, so the control loop never meets a waker lock.
/// With `robot`, it fills in the frames' [`ArmCues`] for the watch at most every 10 ms (the
/// stream's rate; frames in between carry the last ones). It ends when the loop has ended.
///
/// # Errors
/// The OS refused the thread.
pub fn spawn_bridge(
    out: Outputs,
    telemetry: tokio::sync::watch::Sender<Telemetry>,
    events: tokio::sync::mpsc::UnboundedSender<LoopEvent>,
    frames: Option<SyncSender<Telemetry>>,
    robot: Option<Arc<suture_kinematics::Robot>>,
) -> std::io::Result<std::thread::JoinHandle<()>> {
    std::thread::Builder::new()
        .name("suture-telemetry".to_owned())
        .spawn(move || {
            let mut ws = robot.as_ref().map(|r| r.workspace());
            let mut cues = [ArmCues::NONE; ARMS];
            let mut last_cues: Option<Instant> = None;
            loop {
                let mut latest = None;
                let mut ended = false;
                loop {
                    match out.telemetry.try_recv() {
                        Ok(f) => {
                            if let Some(tx) = &frames {
                                // A full recorder queue drops the frame; the recorder counts
                                // it from the `seq` gap (`frames_lost`), so nothing is lost
                                // silently. Gone: the recorder has shut down.
                                let _ = tx.try_send(f);
                            }
                            latest = Some(f);
                        }
                        Err(TryRecvError::Empty) => break,
                        Err(TryRecvError::Disconnected) => {
                            ended = true;
                            break;
                        }
                    }
                }
                if let Some(mut f) = latest {
                    if let (Some(r), Some(ws)) = (&robot, ws.as_mut())
                        && last_cues.is_none_or(|t| t.elapsed() >= Duration::from_millis(10))
                    {
                        cues = arm_cues(r, ws, &f);
                        last_cues = Some(Instant::now());
                    }
                    f.cues = cues;
                    telemetry.send_replace(f);
                }
                while let Ok(ev) = out.events.try_recv() {
                    // Unbounded: fails only when the supervisor (the receiver) has ended, at
                    // shutdown, when no one acts on loop events any more.
                    let _ = events.send(ev);
                }
                while out.retired.try_recv().is_ok() {}
                if ended {
                    break;
                }
                std::thread::sleep(Duration::from_millis(2));
            }
        })
}
