//! Fuzz the MCAP reader (indexed and linear, with every message decoded) and the ros2msg
//! schema parser + CDR decoder. Any panic, abort or OOM is a bug.
#![no_main]

use libfuzzer_sys::fuzz_target;
use suture_recordings::{MessageRef, MsgSchema, ReadOptions, Visitor, read_bytes};

struct DecodeAll(u64);

impl Visitor for DecodeAll {
    fn message(&mut self, m: &MessageRef<'_>) -> suture_recordings::Result<()> {
        if let Ok(v) = m.channel.decode(m.data) {
            let _ = v.to_json();
        }
        self.0 += 1;
        Ok(())
    }
}

/// libfuzzer-sys aborts on every panic. The reader deliberately contains panics raised inside
/// the mcap crate (a known overflow in mcap 0.26's linear reader on malformed uncompressed
/// chunks) and reports them as damage, so let those unwind; any other panic still aborts.
fn install_hook() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        std::panic::set_hook(Box::new(|info| {
            let inside_mcap = info.location().is_some_and(|l| l.file().contains("/mcap-0.26"));
            if !inside_mcap {
                eprintln!("{info}");
                std::process::abort();
            }
        }));
    });
}

fuzz_target!(|data: &[u8]| {
    install_hook();
    let opts = |use_index| ReadOptions { use_index, record_length_limit: 1 << 24 };
    if data.first() == Some(&b'S') && data.len() > 3 {
        // 'S', u16 schema length, schema text, CDR payload.
        let n = usize::from(u16::from_le_bytes([data[1], data[2]]));
        let rest = &data[3..];
        let (text, payload) = rest.split_at(n.min(rest.len()));
        if let Ok(text) = std::str::from_utf8(text) {
            if let Ok(schema) = MsgSchema::parse("fuzz_msgs/msg/Fuzz", text) {
                let _ = schema.decode(payload);
            }
        }
        return;
    }
    for use_index in [true, false] {
        let _ = read_bytes(data, &opts(use_index), &mut DecodeAll(0));
    }
});
