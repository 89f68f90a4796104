//! `nrb play FILE.mcap`: serves a recording to Foxglove over the Foxglove WebSocket protocol on
//! the recording's own clock. The recording's channels, encodings and schemas are advertised as
//! they are in the file and every message goes out with its log time, paced by log time at
//! `--rate`; the server offers the protocol's playback control, so the app's play, pause, speed
//! and seek bar drive the clock, which starts when the first client connects (so that it sees the
//! recording from its start). After a seek, and for a client that subscribes late, the last
//! message before the playback position of each latched channel (the scenario, the plan, each
//! part of the scene) is sent again, so the scene is whole wherever playback stands.

use std::path::PathBuf;
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, anyhow};
use nrb_nodes::foxglove::{
    self, Listener, Options, PlaybackCommand, PlaybackControlRequest, PlaybackState,
    PlaybackStatus, Server, Subscribed,
};
use nrb_nodes::{playback, scene};

#[derive(Debug, Clone)]
pub struct PlayOptions {
    pub file: PathBuf,
    pub addr: String,
    pub rate: f64,
    pub looped: bool,
}

/// How often the playback time goes to the clients while nothing else does.
const TICK: Duration = Duration::from_millis(50);

/// The playback clock: where playback stands and how it moves, in the recording's log time.
#[derive(Debug, Clone)]
pub struct Clock {
    start: u64,
    end: u64,
    /// The position at `anchor`.
    at: u64,
    anchor: Instant,
    playing: bool,
    speed: f64,
    /// Set by a seek, until the player has moved to it.
    sought: bool,
    /// Whether a client has connected yet (until then the clock waits at the start).
    started: bool,
}

impl Clock {
    pub fn new(start: u64, end: u64, speed: f64, now: Instant) -> Self {
        Self {
            start,
            end,
            at: start,
            anchor: now,
            playing: false,
            speed,
            sought: false,
            started: false,
        }
    }

    /// The first client's connection starts the clock; later ones change nothing.
    pub fn start(&mut self, now: Instant) {
        if !self.started {
            self.started = true;
            self.playing = true;
            self.anchor = now;
        }
    }

    /// The position at `now`: log time, never past the end.
    pub fn position(&self, now: Instant) -> u64 {
        if !self.playing {
            return self.at;
        }
        // In nanoseconds since the anchor: log times since the epoch are beyond f64's integers.
        let ran = now.saturating_duration_since(self.anchor).as_nanos() as f64 * self.speed;
        self.at.saturating_add(ran as u64).min(self.end)
    }

    /// Moves the clock to `t` (within the recording) and keeps it going as it was.
    pub fn seek(&mut self, t: u64, now: Instant) {
        self.at = t.clamp(self.start, self.end);
        self.anchor = now;
        self.sought = true;
    }

    /// A client's play, pause, speed and seek: the state the server answers with.
    pub fn apply(&mut self, r: &PlaybackControlRequest, now: Instant) -> PlaybackState {
        self.at = self.position(now);
        self.anchor = now;
        // A speed that is not a positive number leaves the speed as it was.
        if r.playback_speed.is_finite() && r.playback_speed > 0.0 {
            self.speed = f64::from(r.playback_speed);
        }
        if let Some(t) = r.seek_time {
            self.seek(t, now);
        }
        self.playing = r.playback_command == PlaybackCommand::Play;
        self.started = true;
        self.state(now, r.seek_time.is_some())
    }

    pub fn state(&self, now: Instant, did_seek: bool) -> PlaybackState {
        let at = self.position(now);
        PlaybackState {
            status: if at >= self.end && self.playing {
                PlaybackStatus::Ended
            } else if self.playing {
                PlaybackStatus::Playing
            } else {
                PlaybackStatus::Paused
            },
            current_time: at,
            playback_speed: self.speed as f32,
            did_seek,
            request_id: None,
        }
    }
}

/// The clock as the server's callbacks see it: each change wakes the player.
struct Shared(Arc<(Mutex<Clock>, Condvar)>);

impl Shared {
    fn with<R>(&self, f: impl FnOnce(&mut Clock, Instant) -> R) -> R {
        let (lock, wake) = &*self.0;
        let now = Instant::now();
        let r = match lock.lock() {
            Ok(mut c) => f(&mut c, now),
            Err(p) => f(&mut p.into_inner(), now),
        };
        wake.notify_all();
        r
    }
}

impl foxglove::Player for Shared {
    fn control(&self, r: PlaybackControlRequest) -> PlaybackState {
        self.with(|c, now| c.apply(&r, now))
    }

    fn connected(&self) {
        self.with(|c, now| c.start(now));
    }
}

/// What a message is latched under: its channel, and for the scene the part it redraws (its
/// entity ids). `None`: not latched.
fn latch_key(topic: &str, bytes: &[u8]) -> Option<String> {
    if !foxglove::latched(topic) {
        return None;
    }
    if topic != scene::TOPIC {
        return Some(String::new());
    }
    let v: serde_json::Value = serde_json::from_slice(bytes).ok()?;
    let ids: Vec<&str> = v["entities"]
        .as_array()?
        .iter()
        .filter_map(|e| e["id"].as_str())
        .collect();
    Some(ids.join(","))
}

/// A recording ready to serve.
#[derive(Debug)]
pub struct Loaded {
    raw: playback::Raw,
    path: String,
}

/// Reads the recording (bad input: the options, the file).
pub fn load(o: &PlayOptions) -> anyhow::Result<Loaded> {
    if !(o.rate.is_finite() && o.rate > 0.0 && o.rate <= 1e6) {
        return Err(anyhow!(
            "--rate must be a positive speed up to 1e6, got {}",
            o.rate
        ));
    }
    foxglove::parse_addr(&o.addr)?;
    let path = o.file.display().to_string();
    let bytes = std::fs::read(&o.file).with_context(|| format!("cannot read {path}"))?;
    let raw = playback::read_raw(&bytes)
        .with_context(|| format!("{path} is not a readable recording"))?;
    if raw.messages.is_empty() {
        return Err(anyhow!("{path} has no message to play"));
    }
    if let Some(why) = &raw.truncated {
        eprintln!(
            "warning: {path} is damaged ({why}): serving the {} messages before the damage",
            raw.messages.len()
        );
    }
    Ok(Loaded { raw, path })
}

/// Serves the recording until the process is stopped.
pub fn serve(o: &PlayOptions, loaded: Loaded) -> anyhow::Result<()> {
    let Loaded { raw, path } = loaded;
    let (start, end) = match (raw.messages.first(), raw.messages.last()) {
        (Some(a), Some(b)) => (a.0, b.0),
        _ => return Err(anyhow!("{path} has no message to play")),
    };
    let keys: Vec<Option<String>> = raw
        .messages
        .iter()
        .map(|(_, c, b)| latch_key(&raw.channels[*c].topic, b))
        .collect();

    let clock = Arc::new((
        Mutex::new(Clock::new(start, end, o.rate, Instant::now())),
        Condvar::new(),
    ));
    let subscribed = Arc::new(Subscribed::new(&raw.channels));
    // A client that cannot keep up (a burst of a fast loop at a high speed, a stalled client)
    // loses its oldest messages in the SDK: said on standard error, not silent.
    nrb_nodes::foxglove::hear_sdk(Arc::new(AtomicBool::new(false)));
    let server = Server::start(
        &o.addr,
        &raw.channels,
        Options {
            playback: Some((start, end)),
            listener: Some(Arc::new(Listener {
                subscribed: Arc::clone(&subscribed),
                player: Some(Arc::new(Shared(Arc::clone(&clock)))),
            })),
            backlog: None,
            low_priority: false,
        },
    )?;
    eprintln!(
        "nrb play: serving {path} on ws://{}: {} messages on {} channels over {:.1} s, at {}× \
         (Foxglove: Open connection → Foxglove WebSocket)",
        server.addr(),
        raw.messages.len(),
        raw.channels.len(),
        (end - start) as f64 * 1e-9,
        o.rate
    );

    // The last latched messages before `i`, each key once, in log-time order (of `channel`
    // only, if given).
    let latched_before = |i: usize, channel: Option<usize>| -> Vec<usize> {
        let mut seen = std::collections::BTreeSet::new();
        let mut out = Vec::new();
        for k in (0..i).rev() {
            let c = raw.messages[k].1;
            if channel.is_some_and(|ch| ch != c) {
                continue;
            }
            if let Some(key) = &keys[k]
                && seen.insert((c, key.as_str()))
            {
                out.push(k);
            }
        }
        out.reverse();
        out
    };
    // Sent again, a message is stamped with the playback time: a client sees log time move
    // forward only.
    let send = |k: usize, at: Option<u64>| {
        let (t, c, b) = &raw.messages[k];
        server.log(*c, b, at.unwrap_or(*t));
    };

    let n = raw.messages.len();
    let mut next = 0usize;
    let mut last_tick = Instant::now();
    let mut ended = false;
    let (lock, wake) = &*clock;
    loop {
        let now = Instant::now();
        let (pos, sought, playing, speed) = {
            let mut c = lock
                .lock()
                .map_err(|_| anyhow!("the playback clock is poisoned"))?;
            if next == n && c.position(now) >= end && c.playing && !c.sought {
                if o.looped {
                    c.seek(start, now);
                    server.playback_state(c.state(now, true));
                } else if !ended {
                    ended = true;
                    server.playback_state(c.state(now, false));
                }
            }
            let sought = std::mem::take(&mut c.sought);
            (c.position(now), sought.then_some(c.at), c.playing, c.speed)
        };
        if let Some(at) = sought {
            next = raw.messages.partition_point(|m| m.0 < at);
            ended = false;
            for k in latched_before(next, None) {
                send(k, Some(at));
            }
        }
        for ch in 0..subscribed.len() {
            if subscribed.take(ch) {
                // At the log time of the last message sent: what follows is no older.
                let last_sent = next.checked_sub(1).map_or(start, |k| raw.messages[k].0);
                for k in latched_before(next, Some(ch)) {
                    send(k, Some(last_sent));
                }
            }
        }
        let before = next;
        while next < n && raw.messages[next].0 <= pos {
            send(next, None);
            next += 1;
        }
        if next != before || now.duration_since(last_tick) >= TICK {
            server.time(pos);
            last_tick = now;
        }
        let wait = match (playing, raw.messages.get(next)) {
            (true, Some(m)) => Duration::from_nanos(((m.0 - pos) as f64 / speed) as u64).min(TICK),
            _ => TICK,
        };
        let guard = lock
            .lock()
            .map_err(|_| anyhow!("the playback clock is poisoned"))?;
        // Woken early by a client's request.
        let _ = wake
            .wait_timeout(guard, wait)
            .map_err(|_| anyhow!("the playback clock is poisoned"))?;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn request(cmd: PlaybackCommand, speed: f32, seek: Option<u64>) -> PlaybackControlRequest {
        PlaybackControlRequest {
            playback_command: cmd,
            playback_speed: speed,
            seek_time: seek,
            request_id: "r".into(),
        }
    }

    #[test]
    fn the_clock_pauses_seeks_and_changes_speed_in_log_time() {
        let t0 = Instant::now();
        let start = 1_765_000_000_000_000_000u64;
        let mut c = Clock::new(start, start + 10_000_000_000, 2.0, t0);
        // Waits for a client.
        assert_eq!(c.position(t0 + Duration::from_secs(3)), start);
        c.start(t0);
        // Twice as fast: one second of wall time is two of the recording.
        assert_eq!(
            c.position(t0 + Duration::from_secs(1)),
            start + 2_000_000_000
        );
        let s = c.apply(
            &request(PlaybackCommand::Pause, 2.0, None),
            t0 + Duration::from_secs(1),
        );
        assert_eq!(s.status, PlaybackStatus::Paused);
        assert_eq!(
            c.position(t0 + Duration::from_secs(5)),
            start + 2_000_000_000
        );
        // A seek outside the recording lands on its end; playing on from there ends it.
        let s = c.apply(
            &request(PlaybackCommand::Play, 0.5, Some(u64::MAX)),
            t0 + Duration::from_secs(5),
        );
        assert!(s.did_seek && c.sought);
        assert_eq!(s.current_time, start + 10_000_000_000);
        assert_eq!(s.status, PlaybackStatus::Ended);
        // Back to the start at half speed; a speed of zero or NaN keeps the speed.
        c.apply(
            &request(PlaybackCommand::Play, f32::NAN, Some(0)),
            t0 + Duration::from_secs(6),
        );
        assert_eq!(
            c.position(t0 + Duration::from_secs(8)),
            start + 1_000_000_000
        );
        c.apply(
            &request(PlaybackCommand::Play, 0.0, None),
            t0 + Duration::from_secs(8),
        );
        assert_eq!(c.speed, 0.5);
    }
}
