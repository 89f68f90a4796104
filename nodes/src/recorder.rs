//! The recorder process: every message of every topic of the run into `DIR/run.mcap` (JSON with
//! JSON schemas, one channel per topic), the resolved scenario, seed and program version as
//! metadata, and a `foxglove.SceneUpdate` channel. Chunks are closed every half second and every
//! 64 KiB, so a recorder killed with SIGKILL, or stopped by a full disk, loses at most that much
//! (the readers read the complete chunks before it); a SIGINT/SIGTERM, the end of the run, or
//! the loss of every other process finishes the file properly.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use anyhow::Context;
use nrb_bus::{Bus, Role, topic};
use nrb_core::Scenario;
use serde_json::Value;

use crate::observe::{Observer, Seen};
use crate::{Args, announce_within, load_scenario, scene};

/// The channel of the scenario record, written once at the start.
pub const SCENARIO_TOPIC: &str = "/scenario";

/// The `/scenario` record: the resolved scenario, the file it came from, and the sim's seed.
#[derive(Debug, Clone, serde::Serialize, serde::Deserialize, schemars::JsonSchema)]
pub struct ScenarioRecord {
    /// The scenario after validation, as `nrb check` prints it.
    pub scenario: Value,
    /// The scenario file's text.
    pub toml: String,
    pub seed: u64,
}

impl ScenarioRecord {
    /// The record of scenario `s`, read from the file text `toml`, run with the sim's `seed`.
    pub fn new(s: &Scenario, toml: &str, seed: u64) -> Result<Self, serde_json::Error> {
        Ok(Self {
            scenario: serde_json::to_value(s)?,
            toml: toml.to_string(),
            seed,
        })
    }
}

/// The JSON Schema of the `/scenario` channel.
pub fn scenario_schema() -> String {
    let mut s = schemars::schema_for!(ScenarioRecord);
    s.insert("title".into(), Value::from("nrb.Scenario"));
    serde_json::to_string(&s).unwrap_or_default()
}

/// A channel of a run as recorded and as served live: JSON messages with a JSON schema.
#[derive(Debug, Clone)]
pub struct Channel {
    pub topic: &'static str,
    pub schema_name: &'static str,
    pub schema: String,
}

/// Every channel of a run, in the recording's order: `/scenario`, the bus topics, the scene.
pub fn channels() -> Vec<Channel> {
    let mut c = vec![Channel {
        topic: SCENARIO_TOPIC,
        schema_name: "nrb.Scenario",
        schema: scenario_schema(),
    }];
    c.extend(topic::RECORDED.iter().map(|t| Channel {
        topic: t.mcap,
        schema_name: t.schema_name,
        schema: (t.schema)(),
    }));
    c.push(Channel {
        topic: scene::TOPIC,
        schema_name: scene::SCHEMA_NAME,
        schema: scene::schema(),
    });
    c
}

/// Where the recording is written until its start is on disk.
pub fn partial_path(path: &Path) -> PathBuf {
    let mut p = path.as_os_str().to_owned();
    p.push(".partial");
    PathBuf::from(p)
}

/// How often chunks are closed (what a SIGKILL of the recorder can lose at most).
const FLUSH_PERIOD: Duration = Duration::from_millis(500);

/// The compressed size at which a chunk is closed, whatever its age: what a full disk can take
/// with it at most (a 30 s run of the paper's scenario is about 4 MB on disk).
const CHUNK_BYTES: u64 = 64 * 1024;

/// An MCAP file being written: one channel per topic, counts per topic.
pub struct Recording {
    writer: mcap::Writer<BufWriter<File>>,
    channels: BTreeMap<String, u16>,
    counts: BTreeMap<String, u64>,
    last_flush: Instant,
    path: PathBuf,
}

impl std::fmt::Debug for Recording {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recording")
            .field("path", &self.path)
            .field("counts", &self.counts)
            .finish()
    }
}

pub fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

impl Recording {
    /// Creates the file, its channels and the run's metadata, and writes `/scenario`.
    pub fn create(
        path: &Path,
        s: &Scenario,
        toml: &str,
        seed: u64,
        run_id: &str,
        options: &BTreeMap<String, String>,
    ) -> anyhow::Result<Self> {
        // The file takes its name once its start (magic, header, metadata, `/scenario`) is on
        // disk: a recorder killed sooner leaves `run.mcap.partial`, never a `run.mcap` that is not
        // MCAP.
        let partial = partial_path(path);
        let file = File::create(&partial)
            .with_context(|| format!("cannot create the recording {}", partial.display()))?;
        let mut rec = Self::start(path, file, s, toml, seed, run_id, options)
            .and_then(|mut rec| {
                rec.writer.flush()?;
                Ok(rec)
            })
            .with_context(|| format!("cannot write the recording {}", partial.display()))?;
        std::fs::rename(&partial, path)
            .with_context(|| format!("cannot name the recording {}", path.display()))?;
        rec.last_flush = Instant::now();
        Ok(rec)
    }

    fn start(
        path: &Path,
        file: File,
        s: &Scenario,
        toml: &str,
        seed: u64,
        run_id: &str,
        options: &BTreeMap<String, String>,
    ) -> anyhow::Result<Self> {
        let mut writer = mcap::WriteOptions::new()
            .chunk_size(Some(CHUNK_BYTES))
            .create(BufWriter::new(file))?;
        let mut channels = BTreeMap::new();
        for c in self::channels() {
            let id = writer.add_schema(c.schema_name, "jsonschema", c.schema.as_bytes())?;
            let ch = writer.add_channel(id, c.topic, "json", &BTreeMap::new())?;
            channels.insert(c.topic.to_string(), ch);
        }
        let resolved = serde_json::to_string(s)?;
        let mut run = options.clone();
        run.extend(BTreeMap::from([
            ("run_id".to_string(), run_id.to_string()),
            ("seed".to_string(), seed.to_string()),
            ("scenario_name".to_string(), s.name.clone()),
            (
                "program".to_string(),
                format!("nrb {}", env!("CARGO_PKG_VERSION")),
            ),
            ("started_unix_ns".to_string(), now_ns().to_string()),
        ]));
        writer.write_metadata(&mcap::records::Metadata {
            name: "run".into(),
            metadata: run,
        })?;
        writer.write_metadata(&mcap::records::Metadata {
            name: "scenario".into(),
            metadata: BTreeMap::from([
                ("toml".to_string(), toml.to_string()),
                ("resolved_json".to_string(), resolved),
            ]),
        })?;
        let mut rec = Self {
            writer,
            channels,
            counts: BTreeMap::new(),
            last_flush: Instant::now(),
            path: path.to_path_buf(),
        };
        rec.write(SCENARIO_TOPIC, &ScenarioRecord::new(s, toml, seed)?)?;
        rec.write(scene::TOPIC, &scene::world(s, now_ns(), 0, None))?;
        Ok(rec)
    }

    pub fn write<T: serde::Serialize + ?Sized>(
        &mut self,
        topic: &str,
        v: &T,
    ) -> anyhow::Result<()> {
        self.write_bytes(topic, &serde_json::to_vec(v)?)
    }

    /// Writes a message already in its JSON form.
    pub fn write_bytes(&mut self, topic: &str, json: &[u8]) -> anyhow::Result<()> {
        let channel_id = *self
            .channels
            .get(topic)
            .with_context(|| format!("no channel {topic}"))?;
        let count = self.counts.entry(topic.to_string()).or_insert(0);
        let t = now_ns();
        self.writer
            .write_to_known_channel(
                &mcap::records::MessageHeader {
                    channel_id,
                    sequence: *count as u32,
                    log_time: t,
                    publish_time: t,
                },
                json,
            )
            .with_context(|| format!("cannot write the recording {}", self.path.display()))?;
        *count += 1;
        Ok(())
    }

    /// Closes the current chunk if the last one is older than the flush period.
    pub fn maybe_flush(&mut self) -> anyhow::Result<()> {
        if self.last_flush.elapsed() >= FLUSH_PERIOD {
            self.writer
                .flush()
                .with_context(|| format!("cannot write the recording {}", self.path.display()))?;
            self.last_flush = Instant::now();
        }
        Ok(())
    }

    pub fn counts(&self) -> &BTreeMap<String, u64> {
        &self.counts
    }

    /// Writes the per-topic counts as metadata, then the summary and footer.
    pub fn finish(mut self, ended: &str) -> anyhow::Result<BTreeMap<String, u64>> {
        let mut meta: BTreeMap<String, String> = self
            .counts
            .iter()
            .map(|(k, v)| (k.clone(), v.to_string()))
            .collect();
        meta.insert("ended".to_string(), ended.to_string());
        let path = self.path.display().to_string();
        self.writer
            .write_metadata(&mcap::records::Metadata {
                name: "counts".into(),
                metadata: meta,
            })
            .and_then(|_| self.writer.finish())
            .with_context(|| format!("cannot finish the recording {path}"))?;
        Ok(self.counts)
    }
}

pub fn run(args: &Args) -> anyhow::Result<()> {
    let s = load_scenario(&args.scenario)?;
    let toml = std::fs::read_to_string(&args.scenario)?;
    let dir = args.out.clone().context("the recorder needs --out DIR")?;
    std::fs::create_dir_all(&dir)
        .with_context(|| format!("cannot create the output directory {}", dir.display()))?;
    let path = dir.join("run.mcap");
    let bus = Bus::join(&args.run, Role::Recorder.name())?;
    let observer = Observer::subscribe(&bus)?;
    let seed = args.seed(&s);
    // The options the processes ran with that change what they compute (replay needs them).
    let mut options = BTreeMap::new();
    if let Some(d) = args.replan_deviation {
        options.insert("replan_deviation".to_string(), d.to_string());
    }
    if let Some(n) = args.iterations {
        options.insert("iterations".to_string(), n.to_string());
    }
    let mut rec = Recording::create(&path, &s, &toml, seed, &args.run, &options)?;
    announce_within(&bus, Role::Recorder, args.barrier())?;

    let mut painter = scene::Painter::new(&s);
    // Each message written, then the scene it completes; the file flushed after each pass.
    let ended = observer
        .watch(&bus, |seen| match seen {
            Seen::Message(m) => {
                rec.write_bytes(m.topic().mcap, &m.json_bytes())?;
                painter.feed(&m, now_ns(), true, |_, v| rec.write(scene::TOPIC, &v))
            }
            Seen::Passed => rec.maybe_flush(),
        })?
        .name();
    let counts = rec.finish(ended)?;
    let total: u64 = counts.values().sum();
    crate::say!("recorder: {total} messages in {} ({ended})", path.display());
    Ok(())
}
