//! A session's rate limits and the updates it holds back while over them.
//!
//! Two token buckets guard a session. The *update* bucket (`max_messages_per_second` sustained,
//! bursts of twice that) bounds how often the session applies state changes, the part that costs:
//! projecting a named environment, resolving a material family, cloning a large coefficient set.
//! Acks and the hello never draw from it. An update that arrives while the bucket is empty is not
//! dropped: it is coalesced into [`Pending`] (latest wins per part of the state, lighting deltas
//! merged per coefficient), and everything pending is applied at once as soon as a token is
//! available. The frame after that reflects the latest message received, and says so in its
//! `control_seq`.
//!
//! The *read* bucket (ten times the update rate, every message counted) bounds the parsing a
//! flooding client can cause. When it is empty the session stops reading its socket until it
//! refills, so the flood backs up in the client's own send buffer and nothing is lost.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use protocol::api::{BackdropSpec, LightingSpec, OutputSpec, ViewSpec};
use protocol::stream::ControlMessage;
use protocol::LightingTerm;

/// A token bucket: `rate` tokens a second, holding at most `burst`.
#[derive(Debug)]
pub(super) struct TokenBucket {
    rate: f64,
    burst: f64,
    tokens: f64,
    refilled: Instant,
    /// Tokens [`Self::credit`] granted above `burst`, kept until they are taken.
    extra: f64,
}

impl TokenBucket {
    /// A full bucket.
    pub(super) fn new(rate: f64, burst: f64) -> Self {
        Self {
            rate,
            burst,
            tokens: burst,
            refilled: Instant::now(),
            extra: 0.0,
        }
    }

    fn refill(&mut self) {
        let now = Instant::now();
        self.extra = self.extra.min((self.tokens - self.burst).max(0.0));
        self.tokens = (self.tokens + (now - self.refilled).as_secs_f64() * self.rate)
            .min(self.burst + self.extra);
        self.refilled = now;
    }

    /// Adds `n` tokens, beyond the burst if need be, kept until taken: what the bucket would have
    /// let through over a time its owner did not draw on it.
    pub(super) fn credit(&mut self, n: f64) {
        self.refill();
        self.tokens += n;
        self.extra = (self.tokens - self.burst).max(0.0);
    }

    /// Whether a token is there now (without taking it).
    pub(super) fn ready(&mut self) -> bool {
        self.refill();
        self.tokens >= 1.0
    }

    /// Takes `n` tokens; the balance may go negative, which delays the next [`Self::ready`].
    pub(super) fn take(&mut self, n: f64) {
        self.refill();
        self.tokens -= n;
    }

    /// When the bucket next holds a whole token.
    pub(super) fn ready_at(&mut self) -> Instant {
        self.refill();
        let missing = (1.0 - self.tokens).max(0.0);
        self.refilled + Duration::from_secs_f64(missing / self.rate)
    }
}

/// Mode and material changes held back, in order: their effect depends on it (`set_mode` to the
/// wavelet mode drops the material overrides), so only consecutive `set_material`s merge.
pub(super) const MAX_PENDING_MODE_CHANGES: usize = 16;

/// State changes received but not yet applied, coalesced. The parts of a session's state are
/// independent (lighting, backdrop, view, output, mode and material; a lighting replacement also
/// replaces the backdrop, so it drops a held one), so each part keeps only what its
/// latest messages leave: applying them part by part gives the state that applying every message
/// in order would have given.
#[derive(Debug, Default)]
pub(super) struct Pending {
    /// A `set_lighting` that replaces everything before it.
    pub(super) set_lighting: Option<(u32, LightingSpec)>,
    /// `update_lighting` changes after it, latest per coefficient, with the resolution they name
    /// and the last message's sequence number.
    pub(super) lighting_delta: Option<(u32, u32, BTreeMap<u32, [f32; 3]>)>,
    /// The latest `set_backdrop` after the lighting replacement (which drops an earlier one).
    pub(super) backdrop: Option<(u32, Option<BackdropSpec>)>,
    pub(super) view: Option<(u32, ViewSpec)>,
    pub(super) output: Option<(u32, OutputSpec)>,
    /// `set_mode` and `set_material` messages in order.
    pub(super) mode_changes: Vec<ControlMessage>,
    /// Sequence number of the latest message held.
    pub(super) latest_seq: Option<u32>,
    /// Messages merged into a later one since the last flush.
    pub(super) coalesced: u64,
}

impl Pending {
    /// Nothing held.
    pub(super) fn is_empty(&self) -> bool {
        self.latest_seq.is_none()
    }

    /// Whether another mode or material change fits; when not, the session stops reading until
    /// the next flush.
    pub(super) fn has_room(&self) -> bool {
        self.mode_changes.len() < MAX_PENDING_MODE_CHANGES
    }

    /// Holds `msg` (a state change, already validated as a message of its own).
    ///
    /// # Panics
    /// On `hello` and `ack`, which are never held.
    pub(super) fn push(&mut self, msg: ControlMessage) {
        let merged = match msg {
            ControlMessage::SetLighting { seq, lighting } => {
                self.latest_seq = Some(seq);
                // A new lighting replaces the backdrop too.
                let superseded = u64::from(self.lighting_delta.take().is_some())
                    + u64::from(self.backdrop.take().is_some());
                superseded + u64::from(self.set_lighting.replace((seq, lighting)).is_some())
            }
            ControlMessage::SetBackdrop { seq, backdrop } => {
                self.latest_seq = Some(seq);
                u64::from(self.backdrop.replace((seq, backdrop)).is_some())
            }
            ControlMessage::UpdateLighting {
                seq,
                resolution,
                changes,
                backdrop,
            } => {
                self.latest_seq = Some(seq);
                // A backdrop that comes with the delta is held as a `set_backdrop` of its own: both
                // apply before the next frame.
                if let Some(b) = backdrop {
                    self.backdrop = Some((seq, Some(b)));
                }
                match &mut self.lighting_delta {
                    Some((held_seq, held_resolution, held)) if *held_resolution == resolution => {
                        *held_seq = seq;
                        merge(held, &changes);
                        1
                    }
                    slot => {
                        // The first delta held. (Every held delta was checked against the
                        // scene's resolution on arrival, so they all name the same one; were it
                        // otherwise, the newer would be what the client meant last.)
                        let replaced = u64::from(slot.is_some());
                        let mut held = BTreeMap::new();
                        merge(&mut held, &changes);
                        *slot = Some((seq, resolution, held));
                        replaced
                    }
                }
            }
            ControlMessage::SetView { seq, view } => {
                self.latest_seq = Some(seq);
                u64::from(self.view.replace((seq, view)).is_some())
            }
            ControlMessage::SetOutput { seq, output } => {
                self.latest_seq = Some(seq);
                u64::from(self.output.replace((seq, output)).is_some())
            }
            ControlMessage::SetMaterial { seq, material } => {
                self.latest_seq = Some(seq);
                match self.mode_changes.last_mut() {
                    Some(ControlMessage::SetMaterial {
                        seq: held_seq,
                        material: held,
                    }) => {
                        *held_seq = seq;
                        *held = material;
                        1
                    }
                    _ => {
                        self.mode_changes
                            .push(ControlMessage::SetMaterial { seq, material });
                        0
                    }
                }
            }
            ControlMessage::SetMode { seq, mode } => {
                self.latest_seq = Some(seq);
                self.mode_changes
                    .push(ControlMessage::SetMode { seq, mode });
                0
            }
            ControlMessage::Hello { .. } | ControlMessage::Ack { .. } => {
                panic!("hello and ack are handled at once, never held")
            }
        };
        self.coalesced += merged;
    }

    /// The sequence number of the latest message held, and the held messages, one per part in the
    /// order parts are applied (lighting replacement, then its delta, the backdrop, view, output,
    /// mode and material changes), leaving `self` empty; `None` when nothing is held.
    pub(super) fn take(&mut self) -> Option<(u32, Vec<ControlMessage>)> {
        let latest = self.latest_seq.take()?;
        let mut out = Vec::new();
        if let Some((seq, lighting)) = self.set_lighting.take() {
            out.push(ControlMessage::SetLighting { seq, lighting });
        }
        if let Some((seq, resolution, changes)) = self.lighting_delta.take() {
            out.push(ControlMessage::UpdateLighting {
                seq,
                resolution,
                changes: changes
                    .into_iter()
                    .map(|(index, rgb)| LightingTerm { index, rgb })
                    .collect(),
                backdrop: None,
            });
        }
        if let Some((seq, backdrop)) = self.backdrop.take() {
            out.push(ControlMessage::SetBackdrop { seq, backdrop });
        }
        if let Some((seq, view)) = self.view.take() {
            out.push(ControlMessage::SetView { seq, view });
        }
        if let Some((seq, output)) = self.output.take() {
            out.push(ControlMessage::SetOutput { seq, output });
        }
        out.append(&mut self.mode_changes);
        Some((latest, out))
    }
}

/// Applies a delta's changes on top of held ones: later values win, and a zero (a removal) is
/// kept as a change so that it removes the term on apply.
fn merge(held: &mut BTreeMap<u32, [f32; 3]>, changes: &[LightingTerm]) {
    for t in changes {
        held.insert(t.index, t.rgb);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn update(seq: u32, changes: &[(u32, f32)]) -> ControlMessage {
        ControlMessage::UpdateLighting {
            seq,
            resolution: 8,
            changes: changes
                .iter()
                .map(|&(index, v)| LightingTerm { index, rgb: [v; 3] })
                .collect(),
            backdrop: None,
        }
    }

    #[test]
    fn a_backdrop_held_with_a_delta_survives_later_deltas_and_a_replacement_drops_it() {
        let backdrop = protocol::api::BackdropSpec {
            name: "sunset".into(),
            rotation_deg: 30.0,
            exposure_ev: 0.0,
        };
        let mut p = Pending::default();
        p.push(ControlMessage::UpdateLighting {
            seq: 1,
            resolution: 8,
            changes: vec![LightingTerm {
                index: 3,
                rgb: [1.0; 3],
            }],
            backdrop: Some(backdrop.clone()),
        });
        p.push(update(2, &[(3, 2.0)]));
        let (latest, out) = p.take().unwrap();
        assert_eq!(latest, 2);
        assert!(
            matches!(
                &out[..],
                [
                    ControlMessage::UpdateLighting { seq: 2, changes, backdrop: None, .. },
                    ControlMessage::SetBackdrop { seq: 1, backdrop: Some(b) },
                ] if changes.len() == 1 && changes[0].rgb == [2.0; 3] && *b == backdrop
            ),
            "{out:?}"
        );

        p.push(ControlMessage::UpdateLighting {
            seq: 3,
            resolution: 8,
            changes: vec![],
            backdrop: Some(backdrop),
        });
        p.push(ControlMessage::SetLighting {
            seq: 4,
            lighting: protocol::api::LightingSpec::Environment {
                name: "studio".into(),
                rotation_deg: 0.0,
                exposure_ev: 0.0,
                terms: 10,
                weighting: protocol::Weighting::Area,
            },
        });
        let (_, out) = p.take().unwrap();
        assert!(
            matches!(&out[..], [ControlMessage::SetLighting { seq: 4, .. }]),
            "{out:?}"
        );
    }

    #[test]
    fn deltas_merge_per_coefficient_and_a_replacement_supersedes_them() {
        let mut p = Pending::default();
        assert!(p.is_empty());
        p.push(update(1, &[(3, 1.0), (5, 2.0)]));
        p.push(ControlMessage::SetView {
            seq: 2,
            view: ViewSpec::Preset {
                name: "front".into(),
                width: None,
                height: None,
            },
        });
        p.push(update(3, &[(5, 0.0), (7, 4.0)]));
        assert_eq!(p.latest_seq, Some(3));
        assert_eq!(p.coalesced, 1);
        let (latest, held) = p.take().unwrap();
        assert_eq!(latest, 3);
        assert!(p.is_empty() && p.take().is_none());
        assert_eq!(held.len(), 2);
        assert_eq!(held[0], update(3, &[(3, 1.0), (5, 0.0), (7, 4.0)]));
        assert!(matches!(held[1], ControlMessage::SetView { seq: 2, .. }));

        p.push(update(4, &[(1, 1.0)]));
        let set = LightingSpec::Coefficients {
            lighting: protocol::SparseLighting {
                resolution: 8,
                terms: vec![],
            },
            backdrop: None,
        };
        p.push(ControlMessage::SetLighting {
            seq: 5,
            lighting: set.clone(),
        });
        p.push(update(6, &[(2, 1.0)]));
        assert_eq!(
            p.coalesced, 2,
            "the replaced delta counts (the count runs across takes)"
        );
        assert_eq!(
            p.take().unwrap().1,
            vec![
                ControlMessage::SetLighting {
                    seq: 5,
                    lighting: set
                },
                update(6, &[(2, 1.0)])
            ]
        );
    }

    #[test]
    fn a_lighting_replacement_drops_a_held_backdrop_and_one_after_it_applies_after_it() {
        let backdrop = |seq: u32, name: &str| ControlMessage::SetBackdrop {
            seq,
            backdrop: Some(BackdropSpec {
                name: name.into(),
                rotation_deg: 0.0,
                exposure_ev: 0.0,
            }),
        };
        let set = ControlMessage::SetLighting {
            seq: 2,
            lighting: LightingSpec::Coefficients {
                lighting: protocol::SparseLighting {
                    resolution: 8,
                    terms: vec![],
                },
                backdrop: None,
            },
        };
        let mut p = Pending::default();
        p.push(backdrop(1, "sunset"));
        p.push(set.clone());
        p.push(update(3, &[(1, 1.0)]));
        p.push(backdrop(4, "studio"));
        p.push(backdrop(5, "city"));
        // The first backdrop replaced by the lighting, the second by the third.
        assert_eq!(p.coalesced, 2);
        let (latest, held) = p.take().unwrap();
        assert_eq!(latest, 5);
        // Applied in this order, the session ends where every message in order leaves it.
        assert_eq!(held, vec![set, update(3, &[(1, 1.0)]), backdrop(5, "city")]);
    }

    #[test]
    fn mode_changes_keep_their_order_and_only_consecutive_materials_merge() {
        let mut p = Pending::default();
        let material = |seq: u32, v: f64| ControlMessage::SetMaterial {
            seq,
            material: serde_json::json!({ "alpha": v }),
        };
        let mode = |seq: u32, m: &str| ControlMessage::SetMode {
            seq,
            mode: m.into(),
        };
        p.push(material(1, 0.1));
        p.push(material(2, 0.2));
        p.push(mode(3, "wavelet"));
        p.push(mode(4, "triple"));
        p.push(material(5, 0.3));
        assert_eq!(
            p.take().unwrap().1,
            vec![
                material(2, 0.2),
                mode(3, "wavelet"),
                mode(4, "triple"),
                material(5, 0.3)
            ]
        );
        for seq in 0..MAX_PENDING_MODE_CHANGES as u32 {
            assert!(p.has_room());
            p.push(mode(seq, "wavelet"));
        }
        assert!(!p.has_room());
    }

    #[test]
    fn a_bucket_refills_at_its_rate_up_to_its_burst() {
        // 10 tokens a second: margins of 100 ms keep this free of scheduling noise.
        let mut b = TokenBucket::new(10.0, 2.0);
        assert!(b.ready());
        b.take(1.0);
        b.take(1.0);
        b.take(1.0);
        assert!(!b.ready());
        let wait = b.ready_at() - Instant::now();
        assert!(
            wait > Duration::from_millis(100) && wait <= Duration::from_millis(200),
            "{wait:?}"
        );
        std::thread::sleep(Duration::from_millis(300));
        assert!(b.ready());
        b.take(2.0);
        assert!(!b.ready(), "the burst caps the balance at 2");
    }

    #[test]
    fn a_credit_goes_beyond_the_burst_until_it_is_taken() {
        // A slow refill (one token in 100 s) leaves the balance to the credit.
        let mut b = TokenBucket::new(0.01, 2.0);
        b.take(2.0);
        assert!(!b.ready());
        b.credit(5.0);
        for _ in 0..5 {
            assert!(b.ready());
            b.take(1.0);
        }
        assert!(!b.ready(), "five tokens of credit, five taken");
        // Credit on a full bucket lifts it above its burst once; refilling never does.
        let mut b = TokenBucket::new(1000.0, 2.0);
        b.credit(3.0);
        b.take(4.0);
        assert!(b.ready(), "five tokens, four taken");
        b.take(1.0);
        std::thread::sleep(Duration::from_millis(20));
        b.take(2.0);
        assert!(!b.ready(), "refilled to the burst of 2, not beyond");
    }
}
