//! The line between the host and the appliance (a serial cable, or a path through a faulty
//! middlebox), with the damage a real one does to the bytes crossing it: bit errors at a rate per
//! bit, dropped and duplicated bytes, error bursts that overwrite a run of bytes, and a cut after
//! a given number of bytes. Seeded: the same seed damages the same bytes.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// What the line does; every rate is a probability per bit or per byte.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct LineNoise {
    /// Probability that a bit arrives flipped.
    pub bit_error_rate: f64,
    /// Probability that a byte is lost.
    pub drop_rate: f64,
    /// Probability that a byte arrives twice.
    pub duplicate_rate: f64,
    /// Probability that a burst starts at a byte.
    pub burst_rate: f64,
    /// Bytes a burst overwrites with random values.
    pub burst_len: usize,
    /// The line is cut after this many bytes crossed it.
    pub cut_after_bytes: Option<u64>,
}

/// What the line did so far.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LineCounts {
    /// Bytes offered to the line.
    pub bytes: u64,
    /// Bits flipped.
    pub bits_flipped: u64,
    /// Bytes lost.
    pub dropped: u64,
    /// Bytes delivered twice.
    pub duplicated: u64,
    /// Bursts.
    pub bursts: u64,
}

/// One direction of a noisy line.
#[derive(Debug, Clone)]
pub struct NoisyLine {
    noise: LineNoise,
    rng: ChaCha8Rng,
    burst_left: usize,
    counts: LineCounts,
}

impl NoisyLine {
    /// A line with `noise`, its random damage drawn from `seed`.
    pub fn new(noise: LineNoise, seed: u64) -> Self {
        Self {
            noise,
            rng: ChaCha8Rng::seed_from_u64(seed),
            burst_left: 0,
            counts: LineCounts::default(),
        }
    }

    /// Carries `bytes` across, appending what arrives to `out`; `false` once the line is cut
    /// (nothing from the cut on arrives).
    pub fn carry(&mut self, bytes: &[u8], out: &mut Vec<u8>) -> bool {
        let n = self.noise;
        for &byte in bytes {
            if n.cut_after_bytes.is_some_and(|c| self.counts.bytes >= c) {
                return false;
            }
            self.counts.bytes += 1;
            if self.burst_left == 0 && n.burst_len > 0 && self.rng.random_bool(n.burst_rate) {
                self.burst_left = n.burst_len;
                self.counts.bursts += 1;
            }
            let mut b = byte;
            if self.burst_left > 0 {
                self.burst_left -= 1;
                b = self.rng.random();
            } else if n.bit_error_rate > 0.0 {
                for bit in 0..8 {
                    if self.rng.random_bool(n.bit_error_rate) {
                        b ^= 1 << bit;
                        self.counts.bits_flipped += 1;
                    }
                }
            }
            if self.rng.random_bool(n.drop_rate) {
                self.counts.dropped += 1;
                continue;
            }
            out.push(b);
            if self.rng.random_bool(n.duplicate_rate) {
                self.counts.duplicated += 1;
                out.push(b);
            }
        }
        true
    }

    /// What the line did so far.
    pub fn counts(&self) -> LineCounts {
        self.counts
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn carried(noise: LineNoise, len: usize) -> (Vec<u8>, Vec<u8>, NoisyLine) {
        let sent: Vec<u8> = (0..len).map(|i| (i * 7 % 251) as u8).collect();
        let mut line = NoisyLine::new(noise, 3);
        let mut out = Vec::new();
        line.carry(&sent, &mut out);
        (sent, out, line)
    }

    #[test]
    fn a_clean_line_carries_every_byte_unchanged() {
        let (sent, out, line) = carried(LineNoise::default(), 10_000);
        assert_eq!(sent, out);
        assert_eq!(line.counts().bytes, 10_000);
    }

    #[test]
    fn bit_errors_arrive_at_the_rate_asked_and_are_counted() {
        let (sent, out, line) = carried(
            LineNoise {
                bit_error_rate: 1e-3,
                ..Default::default()
            },
            100_000,
        );
        let flipped: u32 = sent
            .iter()
            .zip(&out)
            .map(|(a, b)| (a ^ b).count_ones())
            .sum();
        assert_eq!(u64::from(flipped), line.counts().bits_flipped);
        // 800,000 bits at 1e-3: 800 expected, standard deviation 28.
        assert!((680..=920).contains(&flipped), "{flipped} bits flipped");
    }

    #[test]
    fn drops_duplicates_bursts_and_the_cut_do_what_they_say() {
        let (_, out, line) = carried(
            LineNoise {
                drop_rate: 0.01,
                duplicate_rate: 0.01,
                ..Default::default()
            },
            100_000,
        );
        let c = line.counts();
        assert_eq!(out.len() as u64, 100_000 - c.dropped + c.duplicated);
        assert!((800..=1200).contains(&c.dropped) && (800..=1200).contains(&c.duplicated));
        let (sent, out, line) = carried(
            LineNoise {
                burst_rate: 1e-3,
                burst_len: 8,
                ..Default::default()
            },
            100_000,
        );
        let damaged = sent.iter().zip(&out).filter(|(a, b)| a != b).count() as u64;
        let bursts = line.counts().bursts;
        assert!(bursts > 50 && damaged <= bursts * 8 && damaged > bursts * 6);
        let mut line = NoisyLine::new(
            LineNoise {
                cut_after_bytes: Some(10),
                ..Default::default()
            },
            1,
        );
        let mut out = Vec::new();
        assert!(line.carry(&[1; 6], &mut out));
        assert!(!line.carry(&[2; 6], &mut out));
        assert_eq!(out.len(), 10, "the bytes before the cut arrive");
    }
}
