//! The core's event queue: numbered, timed events kept until the process drains them into the
//! event log. A full queue drops its oldest event and counts it; the numbers show the gap too.

use heapless::Deque;
use kerf_protocol::link::message::{Event, EventKind};

/// Events kept until the process drains them.
pub const EVENT_QUEUE: usize = 64;

/// The bounded queue of events not yet drained.
#[derive(Debug, Clone)]
pub struct EventQueue {
    events: Deque<Event, EVENT_QUEUE>,
    next_number: u32,
    dropped: u32,
}

impl Default for EventQueue {
    fn default() -> Self {
        Self::new()
    }
}

impl EventQueue {
    /// An empty queue; the first event is number 0.
    pub const fn new() -> Self {
        Self {
            events: Deque::new(),
            next_number: 0,
            dropped: 0,
        }
    }

    /// Queues `kind` at `time_ms` with the next number, dropping the oldest event when full.
    pub fn push(&mut self, kind: EventKind, time_ms: u64) {
        let event = Event {
            number: self.next_number,
            time_ms,
            kind,
        };
        self.next_number = self.next_number.wrapping_add(1);
        if self.events.is_full() {
            self.events.pop_front();
            self.dropped = self.dropped.saturating_add(1);
        }
        // Cannot fail: a slot was just freed if the queue was full.
        let _ = self.events.push_back(event);
    }

    /// The oldest event.
    pub fn pop(&mut self) -> Option<Event> {
        self.events.pop_front()
    }

    /// Events dropped because the queue was full.
    pub fn dropped(&self) -> u32 {
        self.dropped
    }
}
