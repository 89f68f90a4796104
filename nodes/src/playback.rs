//! Reading a recording back: every message with its topic and JSON, the metadata records, and
//! whether the file was cut short (a recorder killed before it finished: the completed chunks
//! are read, the rest is reported as truncated).

use std::collections::BTreeMap;

use nrb_bus::Topic;
use nrb_bus::json::{self, FieldError, Wire};
use serde_json::Value;

/// A recorded message that does not fit its topic's type.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{topic} at log time {log_time} ns: {source}")]
pub struct DecodeError {
    pub topic: String,
    pub log_time: u64,
    #[source]
    pub source: FieldError,
}

#[derive(Debug, Clone)]
pub struct Message {
    pub topic: String,
    pub schema: String,
    /// The schema's text (a JSON schema for every channel `nrb` writes).
    pub schema_data: String,
    pub encoding: String,
    pub log_time: u64,
    pub json: Value,
}

#[derive(Debug, Default)]
pub struct Recorded {
    pub messages: Vec<Message>,
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Why reading stopped early, if it did.
    pub truncated: Option<String>,
}

impl Message {
    /// The message as its topic's type; the error names the topic, the log time and the field.
    pub fn decode<T: Wire>(&self) -> Result<Box<T>, DecodeError> {
        json::decode(&self.json).map_err(|source| DecodeError {
            topic: self.topic.clone(),
            log_time: self.log_time,
            source,
        })
    }
}

impl Recorded {
    /// Every message recorded on `topic`, decoded, in recording order.
    pub fn decoded<T: Wire>(&self, topic: Topic<T>) -> Result<Vec<Box<T>>, DecodeError> {
        self.on(topic.mcap).map(Message::decode).collect()
    }

    pub fn on<'a>(&'a self, topic: &'a str) -> impl Iterator<Item = &'a Message> + 'a {
        self.messages.iter().filter(move |m| m.topic == topic)
    }

    pub fn counts(&self) -> BTreeMap<String, u64> {
        let mut c = BTreeMap::new();
        for m in &self.messages {
            *c.entry(m.topic.clone()).or_insert(0) += 1;
        }
        c
    }
}

/// Largest chunk a recording may unpack to: the recorder closes chunks far smaller, so a
/// larger size is damage, and would otherwise be allocated as asked.
const MAX_CHUNK_BYTES: u64 = 1 << 30;

/// The little-endian integers of the MCAP format at byte `i` of `b`, if they fit.
fn u64_at(b: &[u8], i: usize) -> Option<u64> {
    Some(u64::from_le_bytes(
        b.get(i..i.checked_add(8)?)?.try_into().ok()?,
    ))
}

fn u32_at(b: &[u8], i: usize) -> Option<u32> {
    Some(u32::from_le_bytes(
        b.get(i..i.checked_add(4)?)?.try_into().ok()?,
    ))
}

/// The end of the record (an opcode, a u64 length and that many bytes) at byte `i` of `b`, if
/// it fits in `b`.
fn record_end(b: &[u8], i: usize) -> Option<usize> {
    let len = usize::try_from(u64_at(b, i.checked_add(1)?)?).ok()?;
    i.checked_add(9)?
        .checked_add(len)
        .filter(|&end| end <= b.len())
}

/// Where the intact part of a recording ends, and why it ends early: the offset of the first
/// top-level record that runs past the end of the file, or of the first chunk whose content does
/// not unpack to its stated size and checksum, or whose records do not fit in it, or of the first
/// message index that does not match the chunk before it. The mcap reader trusts the lengths
/// inside a chunk and allocates what a damaged one asks for (a flipped bit made it ask for
/// exabytes), so every chunk is checked here first and the reader sees only the intact prefix.
/// The checks unpack each chunk once more than the reader does: a read costs up to twice its
/// decompression. Damage the records cannot place (a checksum of the data section or of the
/// summary that does not match) leaves the whole file to read, and is said.
fn intact_prefix(bytes: &[u8]) -> (usize, Option<String>) {
    let records_fit = |b: &[u8]| -> bool {
        let mut i = 0;
        while i < b.len() {
            match record_end(b, i) {
                Some(end) => i = end,
                None => return false,
            }
        }
        true
    };
    // A chunk's header: its unpacked size, checksum, compression and packed records.
    fn header(body: &[u8]) -> Option<(u64, u32, &[u8], &[u8])> {
        let (size, crc) = (u64_at(body, 16)?, u32_at(body, 24)?);
        let name_len = u32_at(body, 28)? as usize;
        let name = body.get(32..32usize.checked_add(name_len)?)?;
        let at = 32 + name_len;
        let records_len = usize::try_from(u64_at(body, at)?).ok()?;
        let records = body.get(at + 8..(at + 8).checked_add(records_len)?)?;
        Some((size, crc, name, records))
    }
    // A chunk's unpacked records, or what is wrong with it (`Ok(None)`: a compression the mcap
    // reader reports itself).
    let chunk_content = |body: &[u8]| -> Result<Option<Vec<u8>>, String> {
        let Some((size, crc, name, records)) = header(body) else {
            return Err("its header does not fit in it".to_string());
        };
        if size > MAX_CHUNK_BYTES {
            return Err(format!("it claims {size} bytes unpacked"));
        }
        let content = match name {
            b"" => records.to_vec(),
            b"zstd" => zstd::bulk::decompress(records, size as usize)
                .map_err(|e| format!("its zstd data does not unpack: {e}"))?,
            _ => return Ok(None),
        };
        if content.len() as u64 != size {
            return Err(format!("it unpacks to {} bytes, not {size}", content.len()));
        }
        if crc != 0 && crc32fast::hash(&content) != crc {
            return Err("its checksum does not match".to_string());
        }
        if !records_fit(&content) {
            return Err("its records do not fit in it".to_string());
        }
        Ok(Some(content))
    };
    // A message index (channel, then (log time, offset) pairs) matches its chunk when every
    // entry points at a message of that channel and log time in it.
    let index_matches = |body: &[u8], content: &[u8]| -> bool {
        const MESSAGE: u8 = 0x05;
        let (Some(channel), Some(len)) = (body.get(..2), u32_at(body, 2)) else {
            return false;
        };
        let entries = &body[6.min(body.len())..];
        if entries.len() != len as usize || !entries.len().is_multiple_of(16) {
            return false;
        }
        entries.chunks_exact(16).all(|e| {
            let (Some(time), Some(offset)) = (u64_at(e, 0), u64_at(e, 8)) else {
                return false;
            };
            let Ok(at) = usize::try_from(offset) else {
                return false;
            };
            content.get(at) == Some(&MESSAGE)
                && record_end(content, at).is_some()
                && content.get(at + 9..at + 11) == Some(channel)
                && u64_at(content, at + 15) == Some(time)
        })
    };
    let cut = |i: usize| {
        (
            i,
            Some(format!(
                "the record at byte {i} runs past the end of the file"
            )),
        )
    };
    const CHUNK: u8 = 0x06;
    const MESSAGE_INDEX: u8 = 0x07;
    const DATA_END: u8 = 0x0F;
    const FOOTER: u8 = 0x02;
    let mut last_chunk: Option<Vec<u8>> = None;
    let mut unplaced: Option<String> = None;
    let mut i = mcap::MAGIC.len();
    while i < bytes.len() {
        if &bytes[i..] == mcap::MAGIC {
            return (bytes.len(), unplaced);
        }
        let (Some(&op), Some(end)) = (bytes.get(i), record_end(bytes, i)) else {
            return cut(i);
        };
        let body = &bytes[i + 9..end];
        match op {
            CHUNK => match chunk_content(body) {
                Ok(content) => last_chunk = content,
                Err(why) => return (i, Some(format!("a damaged chunk at byte {i}: {why}"))),
            },
            MESSAGE_INDEX => {
                if let Some(content) = &last_chunk
                    && !index_matches(body, content)
                {
                    return (
                        i,
                        Some(format!(
                            "a damaged message index at byte {i}: it does not match its chunk"
                        )),
                    );
                }
            }
            DATA_END => {
                let crc = u32_at(body, 0).unwrap_or(0);
                if crc != 0 && crc32fast::hash(&bytes[..i]) != crc {
                    unplaced.get_or_insert_with(|| {
                        "the data section's checksum does not match: a record outside the chunks is damaged".to_string()
                    });
                }
            }
            FOOTER => {
                // The summary's checksum covers it up to the footer's own checksum field.
                let (start, crc) = (u64_at(body, 0).unwrap_or(0), u32_at(body, 16).unwrap_or(0));
                let covered = (body.len() >= 20).then_some(i + 9 + 16);
                let checked = usize::try_from(start)
                    .ok()
                    .zip(covered)
                    .filter(|&(s, upto)| s > 0 && s <= upto)
                    .map(|(s, upto)| crc32fast::hash(&bytes[s..upto]));
                if crc != 0 && checked != Some(crc) {
                    unplaced.get_or_insert_with(|| {
                        "the summary's checksum does not match: the index at the end of the file is damaged".to_string()
                    });
                }
            }
            _ => {}
        }
        i = end;
    }
    (bytes.len(), unplaced)
}

/// The intact part of a recording and, when that is not the whole file, why (a damaged or cut
/// record): what both readers below start from.
fn intact(bytes: &[u8]) -> anyhow::Result<(mcap::MessageStream<'_>, &[u8], Option<String>)> {
    if !bytes.starts_with(mcap::MAGIC) {
        anyhow::bail!("not an MCAP file: it does not start with the MCAP magic bytes");
    }
    let (intact, damage) = intact_prefix(bytes);
    let stream = mcap::MessageStream::new_with_options(&bytes[..intact], READ.into())
        .map_err(|e| anyhow::anyhow!("not an MCAP file: {e}"))?;
    Ok((stream, &bytes[..intact], damage))
}

/// A cut recording has no end magic: its intact part is read all the same.
const READ: mcap::read::Options = mcap::read::Options::IgnoreEndMagic;

/// Why the reading of `whole` stopped short: the damage found before reading, else the record
/// that failed to read (`stopped`), else a missing footer; `None` for a whole file.
fn why_cut(damage: Option<String>, stopped: Option<String>, whole: &[u8]) -> Option<String> {
    damage
        .or(stopped)
        .or_else(|| (!whole.ends_with(mcap::MAGIC)).then(|| "the file has no footer".to_string()))
}

/// Reads an MCAP recording from its bytes. Errors if the file is not MCAP at all (it does not
/// start with the MCAP magic); a cut or damaged file is read up to its last intact chunk, and
/// `truncated` says why reading stopped.
pub fn read(whole: &[u8]) -> anyhow::Result<Recorded> {
    let (stream, bytes, damage) = intact(whole)?;
    let mut out = Recorded::default();
    for m in stream {
        match m {
            Ok(m) => {
                // A record that is not JSON is kept as null: decoding it then names it.
                let json = serde_json::from_slice(&m.data).unwrap_or(Value::Null);
                let (schema, encoding, schema_data) = m.channel.schema.as_ref().map_or(
                    (String::new(), String::new(), String::new()),
                    |s| {
                        (
                            s.name.clone(),
                            s.encoding.clone(),
                            String::from_utf8_lossy(&s.data).into_owned(),
                        )
                    },
                );
                out.messages.push(Message {
                    topic: m.channel.topic.clone(),
                    schema,
                    schema_data,
                    encoding: format!("{}/{}", m.channel.message_encoding, encoding),
                    log_time: m.log_time,
                    json,
                });
            }
            Err(e) => {
                out.truncated = Some(e.to_string());
                break;
            }
        }
    }
    if let Ok(reader) = mcap::read::LinearReader::new_with_options(bytes, READ.into()) {
        for record in reader {
            match record {
                Ok(mcap::records::Record::Metadata(m)) => {
                    out.metadata.insert(m.name, m.metadata);
                }
                Ok(_) => {}
                Err(e) => {
                    out.truncated.get_or_insert_with(|| e.to_string());
                    break;
                }
            }
        }
    }
    out.truncated = why_cut(damage, out.truncated, whole);
    Ok(out)
}

/// A recording as it is served (`nrb play`): its channels and its messages' bytes untouched.
#[derive(Debug, Default)]
pub struct Raw {
    pub channels: Vec<crate::foxglove::Spec>,
    /// Log time, index into `channels`, bytes; in log-time order.
    pub messages: Vec<(u64, usize, Vec<u8>)>,
    /// Why reading stopped before the end of the file, if it did.
    pub truncated: Option<String>,
}

/// Every message of the intact part of `bytes`, with its channel.
pub fn read_raw(bytes: &[u8]) -> anyhow::Result<Raw> {
    let (stream, _, damage) = intact(bytes)?;
    let mut out = Raw::default();
    let mut index: BTreeMap<u16, usize> = BTreeMap::new();
    let spec = |c: &mcap::Channel<'_>| {
        let (schema_name, schema_encoding, schema) =
            c.schema.as_ref().map_or_else(Default::default, |s| {
                (s.name.clone(), s.encoding.clone(), s.data.to_vec())
            });
        crate::foxglove::Spec {
            topic: c.topic.clone(),
            encoding: c.message_encoding.clone(),
            schema_name,
            schema_encoding,
            schema,
        }
    };
    // An intact file's summary names every channel, those without a message too (a run that
    // never replanned has no `/planner/request` message, but a layout may show it).
    if damage.is_none()
        && let Ok(Some(summary)) = mcap::Summary::read(bytes)
    {
        let mut ids: Vec<u16> = summary.channels.keys().copied().collect();
        ids.sort_unstable();
        for id in ids {
            out.channels.push(spec(&summary.channels[&id]));
            index.insert(id, out.channels.len() - 1);
        }
    }
    for m in stream {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                out.truncated = Some(e.to_string());
                break;
            }
        };
        let i = *index.entry(m.channel.id).or_insert_with(|| {
            out.channels.push(spec(&m.channel));
            out.channels.len() - 1
        });
        out.messages.push((m.log_time, i, m.data.into_owned()));
    }
    // Stable: messages of one log time keep the file's order.
    out.messages.sort_by_key(|m| m.0);
    out.truncated = why_cut(damage, out.truncated, bytes);
    Ok(out)
}
