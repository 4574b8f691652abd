//! The command lease of one arm: who may stream commands to it, keyed by a secret token.
//!
//! A client takes the lease explicitly ([`ArmLease::grant`], the `control/lease` query) and
//! gets a 128-bit token drawn from the operating system's generator; every command and the
//! stop of the lease carry it. The arm publishes only the holder's non-secret label, so
//! knowing the label (every state shows it) gives no power over the arm.
//!
//! Rules, in one place for the arm service and the in-process simulation of the skills
//! service:
//! - [`ArmLease::check`] decides whether a command may run and changes nothing: a refused
//!   command updates no sequence, refreshes no timer. Only once the arm took the command does
//!   [`ArmLease::accepted`] record its sequence and the time it was seen.
//! - A lease whose holder sent nothing for the timeout expires ([`ArmLease::expire`]); one
//!   whose stream still runs buffered commands is not silent.
//! - [`ArmLease::end`] with [`End::Stop`] frees the lease at once; its token is dead, so its
//!   commands still in flight are refused, and renewing it is refused for one timeout
//!   (`arm_stopped`). [`End::Release`] refuses further commands and frees the lease once the
//!   stream has run out.

use dqdmp_msgs::{LeaseGrant, LeaseRequest, LeaseToken};

/// Why a lease operation or a command was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[non_exhaustive]
pub enum LeaseRefusal {
    /// Another lease is held (or the token is not the holder's).
    #[error("arm is leased by {owner}")]
    Leased {
        /// The holder's label.
        owner: String,
    },
    /// A command's token names no lease: nobody holds the arm.
    #[error("no lease held: take one with control/lease first")]
    NoLease,
    /// The token's lease was stopped by its holder.
    #[error("the lease was stopped; take a new lease after {timeout_ms} ms")]
    Stopped {
        /// The lease timeout.
        timeout_ms: u64,
    },
    /// The lease was released: it takes no more commands.
    #[error("the lease was released and takes no more commands")]
    Released,
    /// The sequence is not newer than the lease's last accepted command.
    #[error("stale sequence {sequence} (last {last})")]
    Stale {
        /// The command's sequence.
        sequence: u64,
        /// The last accepted one.
        last: u64,
    },
    /// The operating system's random generator failed: no token can be drawn.
    #[error("no secure random token available: {0}")]
    Entropy(String),
}

impl LeaseRefusal {
    /// The code of the error reply (`ErrorReply::code`).
    pub fn code(&self) -> &'static str {
        match self {
            Self::Leased { .. } => "arm_leased",
            Self::NoLease => "no_lease",
            Self::Stopped { .. } => "arm_stopped",
            Self::Released => "released",
            Self::Stale { .. } => "stale",
            Self::Entropy(_) => "internal",
        }
    }
}

/// How a holder ends its lease.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum End {
    /// Brake now; the buffered commands are dropped (the caller ends the stream).
    Stop,
    /// No more commands; the buffered ones still run, then the lease is free.
    Release,
}

/// What [`ArmLease::end`] did.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Ended {
    /// No lease was held: nothing to do.
    NotHeld,
    /// The holder's lease ended (or, for a release with a running stream, will end).
    Ended {
        /// The holder's label.
        owner: String,
    },
}

#[derive(Debug)]
struct Held {
    owner: String,
    token: LeaseToken,
    last_sequence: Option<u64>,
    last_seen_tick: u64,
    released: bool,
}

#[derive(Debug)]
struct Stopped {
    token: LeaseToken,
    tick: u64,
}

/// The lease of one arm. Times are control ticks (1 ms).
#[derive(Debug)]
pub struct ArmLease {
    held: Option<Held>,
    stopped: Option<Stopped>,
    timeout_ticks: u64,
}

/// A fresh token from the operating system's generator; never a weaker fallback.
fn draw_token() -> Result<LeaseToken, LeaseRefusal> {
    let mut b = [0u8; LeaseToken::LEN];
    getrandom::fill(&mut b).map_err(|e| LeaseRefusal::Entropy(e.to_string()))?;
    Ok(LeaseToken::from_bytes(b))
}

impl ArmLease {
    /// No lease held; a lease expires after `timeout_ticks` of silence.
    pub fn new(timeout_ticks: u64) -> Self {
        Self {
            held: None,
            stopped: None,
            timeout_ticks,
        }
    }

    /// The holder's label.
    pub fn owner(&self) -> Option<&str> {
        self.held.as_ref().map(|h| h.owner.as_str())
    }

    /// Whether `token` is the held lease's.
    pub fn holds(&self, token: &LeaseToken) -> bool {
        self.held.as_ref().is_some_and(|h| h.token == *token)
    }

    /// The lease timeout in ticks (ms).
    pub fn timeout_ticks(&self) -> u64 {
        self.timeout_ticks
    }

    /// Takes or renews the lease at `tick`. `Ok((grant, new))`: `new` when a new lease began
    /// (the caller starts a new command stream), false for a renewal.
    pub fn grant(
        &mut self,
        req: &LeaseRequest,
        tick: u64,
    ) -> Result<(LeaseGrant, bool), LeaseRefusal> {
        let timeout_ms = self.timeout_ticks;
        if let Some(h) = &mut self.held {
            if req.renew.as_ref().is_some_and(|t| *t == h.token) && !h.released {
                h.last_seen_tick = tick;
                let grant = LeaseGrant {
                    owner: h.owner.clone(),
                    token: h.token,
                    timeout_ms,
                };
                return Ok((grant, false));
            }
            return Err(LeaseRefusal::Leased {
                owner: h.owner.clone(),
            });
        }
        if let (Some(st), Some(t)) = (&self.stopped, &req.renew)
            && st.token == *t
            && tick.saturating_sub(st.tick) <= self.timeout_ticks
        {
            return Err(LeaseRefusal::Stopped { timeout_ms });
        }
        let token = draw_token()?;
        self.stopped = None;
        self.held = Some(Held {
            owner: req.owner.clone(),
            token,
            last_sequence: None,
            last_seen_tick: tick,
            released: false,
        });
        Ok((
            LeaseGrant {
                owner: req.owner.clone(),
                token,
                timeout_ms,
            },
            true,
        ))
    }

    /// Whether a command of `token` with `sequence` may run. Changes nothing.
    pub fn check(&self, token: &LeaseToken, sequence: u64) -> Result<(), LeaseRefusal> {
        match &self.held {
            Some(h) if h.token == *token => {
                if h.released {
                    return Err(LeaseRefusal::Released);
                }
                match h.last_sequence {
                    Some(last) if sequence <= last => Err(LeaseRefusal::Stale { sequence, last }),
                    _ => Ok(()),
                }
            }
            held => {
                if self.stopped.as_ref().is_some_and(|s| s.token == *token) {
                    return Err(LeaseRefusal::Stopped {
                        timeout_ms: self.timeout_ticks,
                    });
                }
                match held {
                    Some(h) => Err(LeaseRefusal::Leased {
                        owner: h.owner.clone(),
                    }),
                    None => Err(LeaseRefusal::NoLease),
                }
            }
        }
    }

    /// The arm took the checked command `sequence` at `tick`.
    pub fn accepted(&mut self, sequence: u64, tick: u64) {
        if let Some(h) = &mut self.held {
            h.last_sequence = Some(sequence);
            h.last_seen_tick = tick;
        }
    }

    /// The holder of `token` will send its commands from `from` on again (a stop along the
    /// path replaces the ones not yet run): the sequences from `from` are no longer stale.
    pub fn rewind(&mut self, token: &LeaseToken, from: u64) -> Result<(), LeaseRefusal> {
        self.check(token, u64::MAX)?;
        if let Some(h) = &mut self.held
            && h.last_sequence.is_some_and(|last| last >= from)
        {
            h.last_sequence = from.checked_sub(1);
        }
        Ok(())
    }

    /// The holder of `token` ends its lease at `tick` (see [`End`]). Another token is refused
    /// while a lease is held; with no lease held it is a no-op.
    pub fn end(&mut self, token: &LeaseToken, how: End, tick: u64) -> Result<Ended, LeaseRefusal> {
        let Some(h) = &mut self.held else {
            return Ok(Ended::NotHeld);
        };
        if h.token != *token {
            return Err(LeaseRefusal::Leased {
                owner: h.owner.clone(),
            });
        }
        let owner = h.owner.clone();
        match how {
            End::Stop => {
                self.stopped = Some(Stopped {
                    token: *token,
                    tick,
                });
                self.held = None;
            }
            End::Release => h.released = true,
        }
        Ok(Ended::Ended { owner })
    }

    /// Frees a silent or released lease at `tick` (`stream_active`: the arm still runs
    /// buffered commands of it). Returns the label of a lease that ended, and whether it had
    /// been released rather than gone silent.
    pub fn expire(&mut self, tick: u64, stream_active: bool) -> Option<(String, bool)> {
        if stream_active {
            return None;
        }
        let h = self.held.as_ref()?;
        let released = h.released;
        if released || tick.saturating_sub(h.last_seen_tick) > self.timeout_ticks {
            let owner = h.owner.clone();
            self.held = None;
            return Some((owner, released));
        }
        None
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn req(owner: &str, renew: Option<LeaseToken>) -> LeaseRequest {
        LeaseRequest {
            owner: owner.into(),
            renew,
        }
    }

    #[test]
    fn tokens_are_random_and_only_the_holder_passes() {
        let mut l = ArmLease::new(200);
        let (g, new) = l.grant(&req("skill/a", None), 0).unwrap();
        assert!(new);
        assert_eq!(l.owner(), Some("skill/a"));
        // A second client, even with the same label, gets no lease.
        assert_eq!(
            l.grant(&req("skill/a", None), 1).unwrap_err(),
            LeaseRefusal::Leased {
                owner: "skill/a".into()
            }
        );
        let forged = LeaseToken::from_bytes([0; 16]);
        assert!(matches!(
            l.check(&forged, 1),
            Err(LeaseRefusal::Leased { .. })
        ));
        l.check(&g.token, 0).unwrap();
        l.accepted(0, 2);
        // A refused (stale, forged) command leaves the sequence where it was.
        assert!(matches!(
            l.check(&forged, u64::MAX),
            Err(LeaseRefusal::Leased { .. })
        ));
        l.check(&g.token, 1).unwrap();
        assert!(matches!(
            l.check(&g.token, 0),
            Err(LeaseRefusal::Stale {
                sequence: 0,
                last: 0
            })
        ));
        // Renewal keeps the token.
        let (again, new) = l.grant(&req("skill/a", Some(g.token)), 3).unwrap();
        assert!(!new);
        assert_eq!(again.token, g.token);
        // Two grants draw different tokens.
        let mut m = ArmLease::new(200);
        let (h, _) = m.grant(&req("skill/a", None), 0).unwrap();
        assert_ne!(h.token, g.token);
    }

    #[test]
    fn stop_kills_the_token_and_blocks_its_renewal_for_one_timeout() {
        let mut l = ArmLease::new(200);
        let (g, _) = l.grant(&req("teleop/x", None), 0).unwrap();
        let forged = LeaseToken::from_bytes([7; 16]);
        assert!(matches!(
            l.end(&forged, End::Stop, 5),
            Err(LeaseRefusal::Leased { .. })
        ));
        assert_eq!(l.owner(), Some("teleop/x"));
        assert_eq!(
            l.end(&g.token, End::Stop, 10).unwrap(),
            Ended::Ended {
                owner: "teleop/x".into()
            }
        );
        assert_eq!(l.owner(), None);
        assert!(matches!(
            l.check(&g.token, 100),
            Err(LeaseRefusal::Stopped { .. })
        ));
        assert!(matches!(
            l.grant(&req("teleop/x", Some(g.token)), 100),
            Err(LeaseRefusal::Stopped { .. })
        ));
        assert_eq!(l.end(&g.token, End::Stop, 11).unwrap(), Ended::NotHeld);
        // After the timeout the holder may lease again (with a new token).
        let (h, new) = l.grant(&req("teleop/x", Some(g.token)), 211).unwrap();
        assert!(new);
        assert_ne!(h.token, g.token);
    }

    #[test]
    fn release_runs_out_the_stream_and_silence_expires() {
        let mut l = ArmLease::new(200);
        let (g, _) = l.grant(&req("skill/a", None), 0).unwrap();
        l.accepted(0, 0);
        l.end(&g.token, End::Release, 1).unwrap();
        assert_eq!(l.check(&g.token, 1), Err(LeaseRefusal::Released));
        assert_eq!(l.expire(2, true), None);
        assert_eq!(l.expire(3, false), Some(("skill/a".into(), true)));
        let (g, _) = l.grant(&req("skill/b", None), 10).unwrap();
        assert_eq!(l.expire(210, false), None);
        assert_eq!(l.expire(211, true), None);
        assert_eq!(l.expire(211, false), Some(("skill/b".into(), false)));
        assert_eq!(l.check(&g.token, 5), Err(LeaseRefusal::NoLease));
    }
}
