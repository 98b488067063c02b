//! A sweep split across processes or machines (`--shard I/N`): shard `I` of `N` takes the work items
//! whose key `k` (a trial's subject, an episode's number) has `k % N == I`. An item's result depends
//! only on the item, never on `N` or on where it ran, so the shards' outputs merge into what one
//! unsharded run gives.

use serde::{Deserialize, Serialize};

/// Shard `index` of `count`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: u64,
    pub count: u64,
}

impl Default for Shard {
    fn default() -> Self {
        Self::WHOLE
    }
}

impl Shard {
    /// The whole sweep (`0/1`).
    pub const WHOLE: Shard = Shard { index: 0, count: 1 };

    /// Shard `index` of `count`, or why not.
    pub fn new(index: u64, count: u64) -> Result<Self, String> {
        if count == 0 {
            return Err("a sweep splits into at least 1 shard, not 0".into());
        }
        if index >= count {
            return Err(format!(
                "shard {index} of {count}: shards are numbered 0 to {}",
                count - 1
            ));
        }
        Ok(Self { index, count })
    }

    /// Whether the item of key `key` is this shard's.
    pub fn holds(&self, key: u64) -> bool {
        key % self.count == self.index
    }

    pub fn is_whole(&self) -> bool {
        self.count == 1
    }

    /// Every shard of this shard's count.
    pub fn all(count: u64) -> impl Iterator<Item = Shard> {
        (0..count).map(move |index| Shard { index, count })
    }
}

impl std::fmt::Display for Shard {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}/{}", self.index, self.count)
    }
}

impl std::str::FromStr for Shard {
    type Err = String;
    /// `I/N`, shards numbered from 0 (Slurm's `$SLURM_ARRAY_TASK_ID/$SLURM_ARRAY_TASK_COUNT` with
    /// `--array=0-N-1`, Kubernetes' `$JOB_COMPLETION_INDEX/N`).
    fn from_str(s: &str) -> Result<Self, String> {
        let parse = |part: &str| {
            part.trim().parse::<u64>().map_err(|_| {
                format!("`{s}`: a shard is I/N with whole numbers I < N (for example 0/4)")
            })
        };
        let Some((i, n)) = s.split_once('/') else {
            return Err(format!(
                "`{s}`: a shard is I/N with whole numbers I < N (for example 0/4)"
            ));
        };
        Self::new(parse(i)?, parse(n)?)
    }
}

/// Checks that `shards` are each shard of one count exactly once, in any order.
pub fn check_complete(shards: &[Shard]) -> Result<(), String> {
    let Some(count) = shards.first().map(|s| s.count) else {
        return Err("no shard to merge".into());
    };
    if let Some(other) = shards.iter().find(|s| s.count != count) {
        return Err(format!(
            "shard {other} is of another sweep split than {}/{count}",
            shards[0].index
        ));
    }
    for s in Shard::all(count) {
        match shards.iter().filter(|x| **x == s).count() {
            0 => return Err(format!("shard {s} is missing")),
            1 => {}
            n => return Err(format!("shard {s} is given {n} times")),
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_partition_the_keys_and_parse_with_clear_errors() {
        for count in 1..6 {
            for key in 0..40 {
                let holders = Shard::all(count).filter(|s| s.holds(key)).count();
                assert_eq!(holders, 1, "key {key} of {count} shards");
            }
        }
        assert_eq!("2/5".parse::<Shard>(), Ok(Shard { index: 2, count: 5 }));
        assert_eq!("0/1".parse::<Shard>(), Ok(Shard::WHOLE));
        for bad in ["5/5", "1/0", "x/2", "3", "-1/2"] {
            let e = bad.parse::<Shard>().unwrap_err();
            assert!(e.contains(bad) || e.contains("shard"), "{bad}: {e}");
        }
        assert_eq!(Shard::new(1, 4).unwrap().to_string(), "1/4");
        let all: Vec<Shard> = Shard::all(3).collect();
        assert!(check_complete(&all).is_ok());
        assert!(
            check_complete(&all[..2])
                .unwrap_err()
                .contains("2/3 is missing")
        );
        let twice = [all[0], all[1], all[1], all[2]];
        assert!(
            check_complete(&twice)
                .unwrap_err()
                .contains("given 2 times")
        );
        let mixed = [all[0], Shard::new(1, 2).unwrap()];
        assert!(check_complete(&mixed).unwrap_err().contains("another"));
        assert!(check_complete(&[]).is_err());
    }
}
