//! `suture recordings recover`: rewrite a damaged (e.g. killed mid-recording) file as a valid one.

use std::borrow::Cow;
use std::collections::HashMap;
use std::fs::File;
use std::io::{BufReader, BufWriter};
use std::path::Path;
use std::sync::Arc;

use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
use serde::Serialize;

use crate::error::{Error, Result, io_err};
use crate::reader::{AttachmentRec, ChannelInfo, MessageRef, MetadataRec, ReadReport, Visitor};

/// What `recover` kept.
#[derive(Debug, Clone, Serialize)]
pub struct RecoverReport {
    /// The read of the damaged file (how far it got and why it stopped).
    pub read: ReadReport,
    /// Messages written to the new file.
    pub messages: u64,
    /// Attachments written.
    pub attachments: u64,
    /// Metadata records written.
    pub metadata: u64,
}

struct RecoverVisitor {
    out: mcap::Writer<BufWriter<File>>,
    channels: HashMap<u16, Arc<mcap::Channel<'static>>>,
    attachments: u64,
    metadata: u64,
    failed: Option<mcap::McapError>,
}

impl RecoverVisitor {
    fn note(&mut self, r: mcap::McapResult<()>) {
        if let Err(e) = r {
            self.failed.get_or_insert(e);
        }
    }
}

impl Visitor for RecoverVisitor {
    fn channel(&mut self, ch: &Arc<ChannelInfo>) {
        let schema = (ch.schema_id != 0).then(|| {
            Arc::new(mcap::Schema {
                id: ch.schema_id,
                name: ch.schema_name.clone(),
                encoding: ch.schema_encoding.clone(),
                data: Cow::Owned(ch.schema_data.clone()),
            })
        });
        self.channels.insert(
            ch.id,
            Arc::new(mcap::Channel {
                id: ch.id,
                topic: ch.topic.clone(),
                schema,
                message_encoding: ch.message_encoding.clone(),
                metadata: ch.metadata.clone(),
            }),
        );
    }

    fn message(&mut self, m: &MessageRef<'_>) -> Result<()> {
        if let Some(e) = self.failed.take() {
            return Err(Error::McapWrite(e));
        }
        let Some(channel) = self.channels.get(&m.channel.id) else {
            return Ok(());
        };
        self.out.write(&mcap::Message {
            channel: channel.clone(),
            sequence: m.sequence,
            log_time: m.log_time,
            publish_time: m.publish_time,
            data: Cow::Borrowed(m.data),
        })?;
        Ok(())
    }

    fn attachment(&mut self, a: &AttachmentRec) {
        self.attachments += 1;
        let r = self.out.attach(&mcap::Attachment {
            log_time: a.log_time,
            create_time: a.create_time,
            name: a.name.clone(),
            media_type: a.media_type.clone(),
            data: Cow::Borrowed(&a.data),
        });
        self.note(r);
    }

    fn metadata(&mut self, m: &MetadataRec) {
        self.metadata += 1;
        let r = self.out.write_metadata(&mcap::records::Metadata {
            name: m.name.clone(),
            metadata: m.metadata.clone(),
        });
        self.note(r);
    }
}

/// Reads `input` linearly, keeping every chunk whose CRC checks (everything up to the last
/// complete chunk of a killed recording), and writes a valid, indexed MCAP to `output`.
///
/// # Errors
/// [`Error::Io`] / [`Error::NotMcap`] for the input, [`Error::McapWrite`] for the output.
pub fn recover(input: &Path, output: &Path) -> Result<RecoverReport> {
    let file = File::open(input).map_err(io_err(input))?;
    let size = file.metadata().map_err(io_err(input))?.len();
    let mut src = BufReader::with_capacity(1 << 16, file);
    let mut magic = [0u8; 8];
    if std::io::Read::read_exact(&mut src, &mut magic).is_err() || magic != *mcap::MAGIC {
        return Err(Error::NotMcap {
            path: input.to_path_buf(),
        });
    }
    // Learn the header's profile/library first so the new file keeps them.
    let (profile, library) = header_of(input).unwrap_or_default();
    let out_file = File::create(output).map_err(io_err(output))?;
    let out = mcap::WriteOptions::new()
        .profile(profile)
        .library(if library.is_empty() {
            "suture-recordings recover".to_string()
        } else {
            library
        })
        .compression(Some(mcap::Compression::Zstd))
        .compression_threads(0)
        .create(BufWriter::new(out_file))?;
    let mut v = RecoverVisitor {
        out,
        channels: HashMap::new(),
        attachments: 0,
        metadata: 0,
        failed: None,
    };
    let mut report = ReadReport::start(input, size);
    // Start from the beginning again; the reader skips the magic itself.
    let file = File::open(input).map_err(io_err(input))?;
    let mut src = BufReader::with_capacity(1 << 16, file);
    crate::reader::read_linear_with(
        &mut src,
        LinearReaderOptions::default()
            .with_prevalidate_chunk_crcs(true)
            .with_record_length_limit(crate::reader::ReadOptions::default().record_length_limit),
        &mut v,
        &mut report,
    )?;
    if let Some(e) = v.failed.take() {
        return Err(Error::McapWrite(e));
    }
    v.out.finish()?;
    Ok(RecoverReport {
        messages: report.messages,
        attachments: v.attachments,
        metadata: v.metadata,
        read: report,
    })
}

fn header_of(path: &Path) -> Option<(String, String)> {
    let file = File::open(path).ok()?;
    let mut src = BufReader::new(file);
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default().with_record_length_limit(1 << 20),
    );
    while let Some(event) = reader.next_event() {
        match event.ok()? {
            LinearReadEvent::ReadRequest(n) => {
                let got = std::io::Read::read(&mut src, reader.insert(n)).ok()?;
                if got == 0 {
                    return None;
                }
                reader.notify_read(got);
            }
            LinearReadEvent::Record { data, opcode } => {
                return match mcap::parse_record(opcode, data).ok()? {
                    mcap::records::Record::Header(h) => Some((h.profile, h.library)),
                    _ => None,
                };
            }
        }
    }
    None
}
