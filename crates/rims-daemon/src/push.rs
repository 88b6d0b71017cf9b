//! The push stream of the control socket (`{"cmd":"watch","topics":[…]}`): live poses,
//! rotation rate, status events, marks, run changes and the recorded messages, as JSON lines
//! to every watcher that asked for them.
//!
//! Publishers (the writer and live threads) never wait: each line is formatted once, only
//! when some watcher wants its topic (one atomic load otherwise), and handed to each watcher's
//! bounded queue with `try_send`. A watcher whose queue is full is dropped (its connection is
//! closed with a last `dropped` line), so a slow reader costs neither memory nor time.

use crossbeam_channel::{Receiver, Sender, TrySendError};
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::sync::{Arc, Mutex};

/// Lines that may wait for one watcher; a watcher further behind is dropped (about 4 s of
/// every topic at the default rates).
pub const WATCH_QUEUE_CAPACITY: usize = 1024;

/// A topic of the push stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Topic {
    /// Every live method's pose at the live pose rate (`live.last`'s schema).
    Pose,
    /// The rotation-rate estimate at the pose rate.
    Rate,
    /// The `status` reply body, once a second (generated for each watcher).
    Status,
    /// Health events, as written to `/status`.
    Events,
    /// Control-point marks (button and socket).
    Marks,
    /// Run changes: start, stop, split, note.
    Run,
    /// Recorded messages: topic, schema, log time and the CDR payload (base64), exactly as
    /// written to the file; IMU, platform and encoder messages decimated to ≤ 50 Hz.
    Records,
    /// The guided calibration: its current step (as in `status`), on every change and
    /// twice a second while it runs.
    Calibration,
}

impl Topic {
    /// Every topic.
    pub const ALL: [Topic; 8] = [
        Topic::Pose,
        Topic::Rate,
        Topic::Status,
        Topic::Events,
        Topic::Marks,
        Topic::Run,
        Topic::Records,
        Topic::Calibration,
    ];

    /// The name in `watch` requests and in each line's `"topic"`.
    pub fn name(self) -> &'static str {
        match self {
            Topic::Pose => "pose",
            Topic::Rate => "rate",
            Topic::Status => "status",
            Topic::Events => "event",
            Topic::Marks => "mark",
            Topic::Run => "run",
            Topic::Records => "record",
            Topic::Calibration => "calibration",
        }
    }

    /// The topic of a name.
    pub fn from_name(name: &str) -> Option<Topic> {
        Topic::ALL.into_iter().find(|t| t.name() == name)
    }

    fn bit(self) -> u32 {
        1 << self as u32
    }
}

/// A set of topics.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Topics(u32);

impl Topics {
    /// Every topic.
    pub fn all() -> Topics {
        Topics(Topic::ALL.iter().fold(0, |m, t| m | t.bit()))
    }

    /// Add one.
    pub fn insert(&mut self, t: Topic) {
        self.0 |= t.bit();
    }

    /// Whether `t` is in the set.
    pub fn contains(self, t: Topic) -> bool {
        self.0 & t.bit() != 0
    }

    /// The names, in [`Topic::ALL`] order.
    pub fn names(self) -> Vec<&'static str> {
        Topic::ALL
            .into_iter()
            .filter(|t| self.contains(*t))
            .map(Topic::name)
            .collect()
    }
}

struct Sub {
    topics: Topics,
    tx: Sender<Arc<String>>,
    dropped: Arc<AtomicBool>,
}

/// The publishers' end: shared by the writer thread, the live thread and the control socket.
#[derive(Default)]
pub struct Push {
    subs: Mutex<Vec<Sub>>,
    /// Union of the watchers' topics (the publishers' fast check).
    wanted: AtomicU32,
}

/// One watcher's end.
pub struct Subscription {
    /// Its lines, newline-terminated.
    pub rx: Receiver<Arc<String>>,
    /// Set when the publishers dropped it (its queue was full).
    pub dropped: Arc<AtomicBool>,
}

impl Push {
    /// Whether any watcher wants `t` (one relaxed load).
    #[inline]
    pub fn wants(&self, t: Topic) -> bool {
        self.wanted.load(Ordering::Relaxed) & t.bit() != 0
    }

    /// Add a watcher of `topics`, its queue `capacity` lines long.
    pub fn subscribe(&self, topics: Topics, capacity: usize) -> Subscription {
        let (tx, rx) = crossbeam_channel::bounded(capacity);
        let dropped = Arc::new(AtomicBool::new(false));
        let mut subs = self.subs.lock().unwrap_or_else(|e| e.into_inner());
        subs.push(Sub {
            topics,
            tx,
            dropped: Arc::clone(&dropped),
        });
        self.recompute(&subs);
        Subscription { rx, dropped }
    }

    fn recompute(&self, subs: &[Sub]) {
        let m = subs.iter().fold(0, |m, s| m | s.topics.0);
        self.wanted.store(m, Ordering::Relaxed);
    }

    /// Publish a line on `t` (built by `line`, newline appended here) to every watcher that
    /// wants it; does nothing (and builds nothing) when none does. Watchers that left or
    /// whose queue is full are removed.
    pub fn publish(&self, t: Topic, line: impl FnOnce() -> String) {
        if !self.wants(t) {
            return;
        }
        let mut s = line();
        s.push('\n');
        // the line itself is shared (not copied): every watcher gets the same bytes
        let line = Arc::new(s);
        let mut subs = self.subs.lock().unwrap_or_else(|e| e.into_inner());
        let before = subs.len();
        subs.retain(|sub| {
            if !sub.topics.contains(t) {
                return true;
            }
            match sub.tx.try_send(Arc::clone(&line)) {
                Ok(()) => true,
                Err(TrySendError::Full(_)) => {
                    sub.dropped.store(true, Ordering::Relaxed);
                    false
                }
                Err(TrySendError::Disconnected(_)) => false,
            }
        });
        if subs.len() != before {
            self.recompute(&subs);
        }
    }

    /// Remove watchers marked dropped (a watcher leaving marks its own subscription).
    pub fn prune(&self) {
        let mut subs = self.subs.lock().unwrap_or_else(|e| e.into_inner());
        let before = subs.len();
        subs.retain(|s| !s.dropped.load(Ordering::Relaxed));
        if subs.len() != before {
            self.recompute(&subs);
        }
    }

    /// Number of watchers.
    pub fn watchers(&self) -> usize {
        self.subs.lock().unwrap_or_else(|e| e.into_inner()).len()
    }
}

/// A recorded message as a `record` line: `{"topic":"record","channel":…,"schema":…,
/// "log_time_ns":…,"cdr":"<base64>"}` (one allocation, sized for the line and its newline).
pub fn record_line(channel: &str, schema_name: &str, log_time_ns: u64, cdr: &[u8]) -> String {
    use base64::Engine as _;
    use std::fmt::Write as _;
    let mut s = String::with_capacity(
        96 + channel.len() + schema_name.len() + base64::encoded_len(cdr.len(), true).unwrap_or(0),
    );
    s.push_str("{\"topic\":\"record\",\"channel\":");
    push_json_str(&mut s, channel);
    s.push_str(",\"schema\":");
    push_json_str(&mut s, schema_name);
    let _ = write!(s, ",\"log_time_ns\":{log_time_ns},\"cdr\":\"");
    base64::engine::general_purpose::STANDARD.encode_string(cdr, &mut s);
    s.push_str("\"}");
    s
}

/// Append `text` as a JSON string (quoted; escaped by serde_json when it has to be).
fn push_json_str(s: &mut String, text: &str) {
    if text.bytes().all(|b| b >= 0x20 && b != b'"' && b != b'\\') {
        s.push('"');
        s.push_str(text);
        s.push('"');
    } else {
        s.push_str(&serde_json::Value::from(text).to_string());
    }
}

/// Time-based decimation of one stream to at most one message per `period_ns`.
#[derive(Clone, Copy, Debug)]
pub struct Decimator {
    period_ns: u64,
    next_ns: u64,
}

impl Decimator {
    /// At most one message per `period_ns`.
    pub const fn new(period_ns: u64) -> Self {
        Self {
            period_ns,
            next_ns: 0,
        }
    }

    /// Whether the message at `t_ns` goes out.
    #[inline]
    pub fn take(&mut self, t_ns: u64) -> bool {
        if t_ns < self.next_ns {
            return false;
        }
        // never more than one per period, also after a gap
        self.next_ns = t_ns.max(self.next_ns) + self.period_ns;
        true
    }
}

/// The recorded streams' decimation period for the push stream (50 Hz).
pub const RECORD_DECIMATION_NS: u64 = 20_000_000;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nothing_is_built_without_watchers_and_a_full_queue_drops_the_watcher() {
        let push = Push::default();
        push.publish(Topic::Pose, || unreachable!("no watcher: never built"));
        let mut only_marks = Topics::default();
        only_marks.insert(Topic::Marks);
        let slow = push.subscribe(only_marks, 2);
        let fast = push.subscribe(Topics::all(), 100);
        push.publish(Topic::Pose, || "p".into());
        assert!(slow.rx.is_empty());
        for _ in 0..3 {
            push.publish(Topic::Marks, || "m".into());
        }
        assert!(slow.dropped.load(Ordering::Relaxed));
        assert_eq!(push.watchers(), 1);
        assert_eq!(fast.rx.len(), 4);
        assert_eq!(&*fast.rx.recv().unwrap(), "p\n");
        drop(fast);
        push.publish(Topic::Marks, || "m".into());
        assert_eq!(push.watchers(), 0);
        assert!(!push.wants(Topic::Marks));
    }

    #[test]
    fn decimation_keeps_at_most_one_per_period() {
        let mut d = Decimator::new(RECORD_DECIMATION_NS);
        let kept = (0..1000u64)
            .filter(|k| d.take(1_000_000_000 + k * 1_000_000))
            .count();
        assert_eq!(kept, 50);
    }

    #[test]
    fn record_lines_are_json_with_base64() {
        let l = record_line(
            "/nav/pose",
            "geometry_msgs/msg/PoseStamped",
            7,
            &[0, 1, 2, 255],
        );
        let v: serde_json::Value = serde_json::from_str(&l).unwrap();
        assert_eq!(v["topic"], "record");
        assert_eq!(v["channel"], "/nav/pose");
        assert_eq!(v["schema"], "geometry_msgs/msg/PoseStamped");
        assert_eq!(v["cdr"], "AAEC/w==");
        assert_eq!(v["log_time_ns"], 7);
        assert!(
            l.capacity() > l.len(),
            "room for the newline: no reallocation"
        );
        // names that need escaping stay valid JSON
        let l = record_line("/a\"b\\c\n", "s", u64::MAX, &[]);
        let v: serde_json::Value = serde_json::from_str(&l).unwrap();
        assert_eq!(v["channel"], "/a\"b\\c\n");
        assert_eq!(v["log_time_ns"], u64::MAX);
        assert_eq!(v["cdr"], "");
    }
}
