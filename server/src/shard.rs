//! Which replica serves which scene: the scene catalogue cut into shards by the router's own
//! consistent hash, so that a replica loads exactly the scenes the router sends it.
//!
//! The router is nginx with `hash $relight_scene consistent` over an upstream of the replicas
//! (deploy/, docs/DEPLOY.md). That is the ketama ring of `ngx_http_upstream_hash_module`, which
//! [`Ring`] reproduces exactly:
//!
//! * each upstream server name `host:port` (as written in the upstream block) puts 160 points on a
//!   32-bit circle (weight 1): point `k` is `crc32(host ‖ 0x00 ‖ port ‖ prev)`, with `prev` the
//!   previous point's hash as 4 little-endian bytes (0 for the first); a name without a `:port`
//!   suffix hashes with an empty port, and `unix:PATH` hashes `PATH` alone;
//! * the points are sorted by hash, and of equal hashes only the first is kept;
//! * a key goes to the first point whose hash is at least `crc32(key)`, wrapping past the last.
//!
//! CRC-32 is the IEEE polynomial (`crc32fast`). Adding a member moves only the keys the new member
//! takes; removing one moves only its own keys (consistent hashing), so a rollout that adds a
//! replica leaves every other replica's scenes where they were. nginx's `qsort` is not stable, so
//! two members' points with the same 32-bit hash (about one chance in 27,000 for 8 members) could
//! order either way: [`Ring::new`] refuses such a ring rather than guess.

use scenes::shard::{Shard, MAX_SHARDS};

/// Points each member puts on the circle (nginx: `weight · 160`, weight 1).
pub const POINTS_PER_MEMBER: usize = 160;

/// The router's consistent-hash ring over its upstream members.
#[derive(Clone, Debug)]
pub struct Ring {
    members: Vec<String>,
    /// `(hash, member)`, ascending by hash, hashes distinct.
    points: Vec<(u32, u32)>,
}

/// `host` and `port` of an upstream server name, as nginx splits it for hashing.
fn host_and_port(name: &str) -> (&[u8], &[u8]) {
    let bytes = name.as_bytes();
    if bytes.len() >= 5 && bytes[..5].eq_ignore_ascii_case(b"unix:") {
        return (&bytes[5..], b"");
    }
    for j in 0..bytes.len() {
        let c = bytes[bytes.len() - j - 1];
        if c == b':' {
            return (&bytes[..bytes.len() - j - 1], &bytes[bytes.len() - j..]);
        }
        if !c.is_ascii_digit() {
            break;
        }
    }
    (bytes, b"")
}

impl Ring {
    /// The ring of `members` (upstream server names, `host:port`), at most [`MAX_SHARDS`], each
    /// distinct and non-empty.
    pub fn new(members: Vec<String>) -> Result<Self, String> {
        if members.is_empty() || members.len() > MAX_SHARDS as usize {
            return Err(format!(
                "a ring has 1 to {MAX_SHARDS} members, not {}",
                members.len()
            ));
        }
        for (i, m) in members.iter().enumerate() {
            if m.is_empty() || m.chars().any(|c| c.is_whitespace() || c == ',' || c == ';') {
                return Err(format!("member {i} ({m:?}) is not an upstream server name"));
            }
            if members[..i].contains(m) {
                return Err(format!("member {m:?} is listed twice"));
            }
        }
        let mut points = Vec::with_capacity(members.len() * POINTS_PER_MEMBER);
        for (m, name) in members.iter().enumerate() {
            let (host, port) = host_and_port(name);
            let mut base = crc32fast::Hasher::new();
            base.update(host);
            base.update(&[0]);
            base.update(port);
            let mut previous = 0u32;
            for _ in 0..POINTS_PER_MEMBER {
                let mut h = base.clone();
                h.update(&previous.to_le_bytes());
                previous = h.finalize();
                points.push((previous, m as u32));
            }
        }
        points.sort_unstable();
        for w in points.windows(2) {
            if w[0].0 == w[1].0 && w[0].1 != w[1].1 {
                return Err(format!(
                    "members {:?} and {:?} put a point on the same hash {:08x}, which nginx may order either way; rename one",
                    members[w[0].1 as usize], members[w[1].1 as usize], w[0].0
                ));
            }
        }
        points.dedup_by_key(|p| p.0);
        Ok(Self { members, points })
    }

    /// The members, in the order given.
    pub fn members(&self) -> &[String] {
        &self.members
    }

    /// Which member the router sends `key` to (an index into [`Self::members`]), all members up.
    pub fn member_of(&self, key: &str) -> usize {
        let h = crc32fast::hash(key.as_bytes());
        let at = self.points.partition_point(|p| p.0 < h);
        self.points[at % self.points.len()].1 as usize
    }
}

/// The members of `count` replicas from `spec`: either a template holding `{i}` (replaced by 0 to
/// `count − 1`, e.g. `relight-{i}.relight.relight.svc.cluster.local:8080`, a StatefulSet's pods) or
/// exactly `count` comma-separated names, as the router's upstream lists them.
pub fn members(spec: &str, count: u32) -> Result<Vec<String>, String> {
    if spec.contains("{i}") {
        return Ok((0..count)
            .map(|i| spec.replace("{i}", &i.to_string()))
            .collect());
    }
    let names: Vec<String> = spec.split(',').map(|s| s.trim().to_string()).collect();
    if names.len() != count as usize {
        return Err(format!(
            "{} members named for {count} shards: give one upstream name per shard, or a template with {{i}}",
            names.len()
        ));
    }
    Ok(names)
}

/// This replica's share of the catalogue: shard `index` of `count`, the scenes whose id the ring
/// sends to member `index`.
///
/// # Running fewer members than the ring names
/// An autoscaled StatefulSet runs members `0 .. k` of the `count` the router lists, for any `k`
/// from a minimum `min` up to `count` (it adds and removes the highest ordinals; nginx puts no
/// points for a member whose name does not resolve, so it routes on the ring of the first `k`).
/// Consistent hashing makes the share of a member only shrink as members are added after it, so
/// member `index` serves correctly for every such `k` if it holds its share of the ring of the
/// first `max(index + 1, min)` members: the largest share it can be given. With `min = count`
/// (the default) that is the whole ring's share, and the shards partition the catalogue.
#[derive(Clone, Debug)]
pub struct CatalogueShard {
    /// Which replica of how many.
    pub shard: Shard,
    /// The ring over every member (the router's, all members running).
    ring: Ring,
    /// The ring this replica's share is taken from: the first `max(index + 1, min)` members.
    share: Ring,
}

impl CatalogueShard {
    /// Shard `shard` of the catalogue over the ring of `members` (one per shard, in shard order),
    /// with at least `min_members` of them running (`None`: all of them).
    pub fn new(
        shard: Shard,
        members: Vec<String>,
        min_members: Option<u32>,
    ) -> Result<Self, String> {
        if members.len() != shard.count as usize {
            return Err(format!(
                "{} members for {} shards",
                members.len(),
                shard.count
            ));
        }
        let min = min_members.unwrap_or(shard.count);
        if min == 0 || min > shard.count {
            return Err(format!(
                "at least 1 and at most {} members run, not {min}",
                shard.count
            ));
        }
        let first = (shard.index + 1).max(min) as usize;
        Ok(Self {
            shard,
            share: Ring::new(members[..first].to_vec())?,
            ring: Ring::new(members)?,
        })
    }

    /// Whether this replica serves scene `id` (with any number of members running from the
    /// minimum up).
    pub fn holds(&self, id: &str) -> bool {
        self.share.member_of(id) == self.shard.index as usize
    }

    /// The member (upstream name) that serves scene `id` when every member runs.
    pub fn holder_of(&self, id: &str) -> &str {
        &self.ring.members()[self.ring.member_of(id)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn names(n: usize) -> Vec<String> {
        (0..n)
            .map(|i| format!("relight-{i}.relight.relight.svc.cluster.local:8080"))
            .collect()
    }

    #[test]
    fn names_split_as_nginx_splits_them() {
        let split = |s| {
            let (h, p) = host_and_port(s);
            (
                String::from_utf8(h.to_vec()).unwrap(),
                String::from_utf8(p.to_vec()).unwrap(),
            )
        };
        assert_eq!(split("127.0.0.1:8081"), ("127.0.0.1".into(), "8081".into()));
        assert_eq!(split("relight-0.svc"), ("relight-0.svc".into(), "".into()));
        assert_eq!(split("UNIX:/run/r.sock"), ("/run/r.sock".into(), "".into()));
        assert_eq!(split("[::1]:80"), ("[::1]".into(), "80".into()));
        assert_eq!(split("host:"), ("host".into(), "".into()));
    }

    /// The first points of a member, computed by hand from the definition with `crc32fast` on
    /// the concatenated bytes (the ring feeds the hasher in pieces).
    #[test]
    fn points_follow_the_ketama_definition() {
        let ring = Ring::new(vec!["127.0.0.1:8081".into()]).unwrap();
        let mut previous = 0u32;
        let mut expected = Vec::new();
        for _ in 0..POINTS_PER_MEMBER {
            let mut bytes = b"127.0.0.1\x008081".to_vec();
            bytes.extend_from_slice(&previous.to_le_bytes());
            previous = crc32fast::hash(&bytes);
            expected.push(previous);
        }
        expected.sort_unstable();
        assert_eq!(
            ring.points.iter().map(|p| p.0).collect::<Vec<_>>(),
            expected
        );
    }

    #[test]
    fn keys_spread_over_the_members_and_move_only_to_a_new_member() {
        let keys: Vec<String> = (0..4000).map(|i| format!("scene-{i}")).collect();
        let four = Ring::new(names(4)).unwrap();
        let five = Ring::new(names(5)).unwrap();
        let mut per_member = [0usize; 4];
        for k in &keys {
            per_member[four.member_of(k)] += 1;
            let (a, b) = (four.member_of(k), five.member_of(k));
            assert!(
                a == b || b == 4,
                "{k} moved from {a} to {b}, not to the new member"
            );
        }
        // 160 points a member: each holds its quarter within ±35%.
        for n in per_member {
            assert!((650..=1350).contains(&n), "{per_member:?}");
        }
        let moved = keys.iter().filter(|k| five.member_of(k) == 4).count();
        assert!(
            (400..=1200).contains(&moved),
            "{moved} of 4000 moved to the fifth"
        );
    }

    #[test]
    fn shards_partition_the_catalogue() {
        let shards: Vec<CatalogueShard> = (0..3)
            .map(|index| CatalogueShard::new(Shard { index, count: 3 }, names(3), None).unwrap())
            .collect();
        for i in 0..500 {
            let id = format!("s{i}");
            let holders: Vec<u32> = shards
                .iter()
                .filter(|s| s.holds(&id))
                .map(|s| s.shard.index)
                .collect();
            assert_eq!(holders.len(), 1, "{id}: {holders:?}");
            assert_eq!(shards[0].holder_of(&id), names(3)[holders[0] as usize]);
        }
    }

    /// With between `min` and all members running, the members running hold every scene the ring
    /// of the running ones sends them.
    #[test]
    fn members_hold_their_scenes_for_every_count_from_the_minimum() {
        let (count, min) = (6u32, 2u32);
        let shards: Vec<CatalogueShard> = (0..count)
            .map(|index| CatalogueShard::new(Shard { index, count }, names(6), Some(min)).unwrap())
            .collect();
        let mut held = vec![0usize; count as usize];
        for k in min..=count {
            let running = Ring::new(names(k as usize)).unwrap();
            for i in 0..1000 {
                let id = format!("scene-{i}");
                let member = running.member_of(&id);
                assert!(
                    shards[member].holds(&id),
                    "{id} with {k} running: member {member}"
                );
            }
        }
        for i in 0..1000 {
            for (m, s) in shards.iter().enumerate() {
                held[m] += usize::from(s.holds(&format!("scene-{i}")));
            }
        }
        // The first `min` hold about 1/min each, member i beyond about 1/(i + 1).
        for (m, &n) in held.iter().enumerate() {
            let expected = 1000.0 / (m as f64 + 1.0).max(min as f64);
            assert!((n as f64 - expected).abs() < 0.35 * expected, "{held:?}");
        }
    }

    #[test]
    fn bad_member_lists_are_refused() {
        assert!(Ring::new(vec![]).is_err());
        assert!(Ring::new(vec!["a:1".into(), "a:1".into()]).is_err());
        assert!(Ring::new(vec!["a b:1".into()]).is_err());
        assert_eq!(
            members("r-{i}:80", 3).unwrap(),
            ["r-0:80", "r-1:80", "r-2:80"]
        );
        assert_eq!(members("a:1, b:2", 2).unwrap(), ["a:1", "b:2"]);
        assert!(members("a:1,b:2", 3)
            .unwrap_err()
            .contains("2 members named for 3"));
        assert!(CatalogueShard::new(Shard { index: 0, count: 2 }, names(3), None).is_err());
        assert!(CatalogueShard::new(Shard { index: 0, count: 3 }, names(3), Some(4)).is_err());
        assert!(CatalogueShard::new(Shard { index: 0, count: 3 }, names(3), Some(0)).is_err());
    }
}
