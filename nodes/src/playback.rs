//! Reading a recording back: every message with its topic and JSON, the metadata records, and
//! whether the file was cut short (a recorder killed before it finished: the completed chunks
//! are read, the rest is reported as truncated).

use std::collections::BTreeMap;

use serde_json::Value;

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

impl Recorded {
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
