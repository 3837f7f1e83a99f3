//! Writes a synthetic demonstration recording: `make_demo OUT.mcap SECONDS` (both arms at 1 kHz,
//! 10 joints, a primitive every 2 s). Used by `bench/export_throughput.sh`.

use std::path::PathBuf;

use suture_recordings::{
    Arm, Frame, Pose, PrimitiveEvent, PrimitiveEventKind, Recorder, RecorderOptions,
};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut args = std::env::args().skip(1);
    let out = PathBuf::from(args.next().ok_or("usage: make_demo OUT.mcap SECONDS")?);
    let seconds: u64 = args
        .next()
        .ok_or("usage: make_demo OUT.mcap SECONDS")?
        .parse()?;
    let names: Vec<String> = (0..10).map(|i| format!("joint_{i}")).collect();
    let mut rec = Recorder::create(&out, RecorderOptions::default())?;
    let t0: u64 = 1_700_000_000_000_000_000;
    let mut q = [0.0; 10];
    for i in 0..seconds * 1000 {
        let t = t0 + i * 1_000_000;
        if i % 2000 == 0 || i % 2000 == 1900 {
            for arm in Arm::ALL {
                rec.write_primitive_event(&PrimitiveEvent {
                    t_ns: t,
                    primitive: ["approach", "bite", "pull"][(i / 2000 % 3) as usize].into(),
                    arm,
                    kind: if i % 2000 == 0 {
                        PrimitiveEventKind::Start
                    } else {
                        PrimitiveEventKind::End
                    },
                    stitch_index: (i / 6000) as i32,
                    condition_json: "{\"depth\":0.004,\"target\":[0.1,0.2,0.3]}".into(),
                })?;
            }
        }
        for arm in Arm::ALL {
            for (k, v) in q.iter_mut().enumerate() {
                *v = ((i as f64) * 0.001 * (k as f64 + 1.0)).sin();
            }
            let p = Pose {
                position: [q[0], q[1], q[2]],
                orientation: [0.0, 0.0, 0.0, 1.0],
            };
            rec.write_frame(&Frame {
                arm,
                t_ns: t,
                joint_names: &names,
                q: &q,
                dq: &q,
                tau: &q,
                flange: p,
                tip: p,
                wrench_estimated: [q[3]; 6],
                wrench_sensor: [q[4]; 6],
                jaw: q[5],
                tool_motors: &q[..4],
            })?;
        }
    }
    rec.finish()?;
    Ok(())
}
