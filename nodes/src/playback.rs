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

/// Reads an MCAP recording from its bytes. Errors only if the file is not MCAP at all; a cut
/// file is read up to its last complete chunk.
pub fn read(bytes: &[u8]) -> anyhow::Result<Recorded> {
    let options = mcap::read::Options::IgnoreEndMagic;
    let mut out = Recorded::default();
    let stream = mcap::MessageStream::new_with_options(bytes, options.into())
        .map_err(|e| anyhow::anyhow!("not an MCAP file: {e}"))?;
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
    if let Ok(reader) = mcap::read::LinearReader::new_with_options(bytes, options.into()) {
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
    if out.truncated.is_none() && !bytes.ends_with(mcap::MAGIC) {
        out.truncated = Some("the file has no footer".to_string());
    }
    Ok(out)
}
