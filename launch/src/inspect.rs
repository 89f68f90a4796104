//! `nrb inspect FILE.mcap`: topics with their message counts and schemas, the time range, the
//! run's metadata (scenario, seed, program), whether the file is complete or was cut short, and
//! the messages that do not decode through their topic's type (damaged records).

use std::path::Path;

use anyhow::Context;
use serde_json::json;

pub fn inspect(path: &Path, as_json: bool) -> anyhow::Result<bool> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let rec = nrb_nodes::playback::read(&bytes)
        .with_context(|| format!("{} is not a readable recording", path.display()))?;
    let counts = rec.counts();
    // Every message of a protocol topic through its type: what a reader of the file would hit.
    let damaged: Vec<String> = rec
        .messages
        .iter()
        .filter_map(|m| {
            let e = nrb_bus::Message::decode(&m.topic, &m.json)?.err()?;
            Some(format!("{} at log time {} ns: {e}", m.topic, m.log_time))
        })
        .collect();
    let first = rec.messages.iter().map(|m| m.log_time).min();
    let last = rec.messages.iter().map(|m| m.log_time).max();
    let run = rec.metadata.get("run").cloned().unwrap_or_default();
    let schema_of = |topic: &str| {
        rec.on(topic)
            .next()
            .map(|m| (m.schema.clone(), m.encoding.clone()))
            .unwrap_or_default()
    };
    if as_json {
        let topics: Vec<_> = counts
            .iter()
            .map(|(t, n)| {
                let (schema, encoding) = schema_of(t);
                json!({"topic": t, "count": n, "schema": schema, "encoding": encoding})
            })
            .collect();
        let doc = json!({
            "file": path.display().to_string(),
            "truncated": rec.truncated.is_some(),
            "truncation": rec.truncated,
            "messages": rec.messages.len(),
            "start_ns": first, "end_ns": last,
            "run": run,
            "recorded_counts": rec.metadata.get("counts"),
            "topics": topics,
            "damaged": damaged,
        });
        outln!("{}", serde_json::to_string_pretty(&doc)?);
    } else {
        outln!("file:      {}", path.display());
        match &rec.truncated {
            None => outln!("status:    complete"),
            Some(why) => {
                outln!("status:    TRUNCATED — read up to the last complete chunk ({why})")
            }
        }
        outln!(
            "scenario:  {}   seed: {}   program: {}",
            run.get("scenario_name").map_or("?", String::as_str),
            run.get("seed").map_or("?", String::as_str),
            run.get("program").map_or("?", String::as_str)
        );
        if let (Some(a), Some(b)) = (first, last) {
            outln!(
                "time:      {:.3} s of wall clock ({} .. {} ns since 1970)",
                (b - a) as f64 * 1e-9,
                a,
                b
            );
        }
        outln!("messages:  {}", rec.messages.len());
        if !damaged.is_empty() {
            outln!(
                "damaged:   {} messages do not fit their topic's type; the first: {}",
                damaged.len(),
                damaged[0]
            );
        }
        for (t, n) in &counts {
            let (schema, encoding) = schema_of(t);
            outln!("  {t:<24} {n:>8}  {schema} ({encoding})");
        }
    }
    if !damaged.is_empty() {
        eprintln!(
            "warning: {} holds {} damaged messages",
            path.display(),
            damaged.len()
        );
    }
    Ok(rec.truncated.is_none())
}
