//! A random number generator that reproduces NumPy's `default_rng` stream.
//!
//! The shared data sets were drawn with `numpy.random.default_rng(seed)`
//! (`shared/data/README.md`). Reproducing that stream here, rather than using an
//! arbitrary Rust RNG, means `generate --seed 710020002` rebuilds the public
//! validation files bit for bit, which is the strongest check that the
//! generators follow the definition, and makes every instance reproducible on
//! any machine and thread count (the stream is pure integer arithmetic).
//!
//! Three pieces, each implemented from NumPy's documented algorithms:
//! * [`SeedSequence`]: NumPy's entropy pool (O'Neill's seed_seq design, pool of
//!   four 32-bit words) turning a seed (or a tuple such as
//!   `(run seed, actor, worker, counter)`) into generator state;
//! * [`Pcg64`]: the 128-bit PCG-XSL-RR generator behind `default_rng`;
//! * [`Pcg64::standard_normal`]: the 256-box ziggurat of NumPy's
//!   `standard_normal`, its tables rebuilt from the Marsaglia-Tsang recurrence.

use std::sync::OnceLock;

const POOL_SIZE: usize = 4;
const INIT_A: u32 = 0x43b0_d7e5;
const MULT_A: u32 = 0x931e_8875;
const INIT_B: u32 = 0x8b51_f9dd;
const MULT_B: u32 = 0x58f3_8ded;
const MIX_MULT_L: u32 = 0xca01_f9dd;
const MIX_MULT_R: u32 = 0x4973_f715;
const XSHIFT: u32 = 16;

/// NumPy's `SeedSequence` for non-negative integer entropy (no spawn key).
#[derive(Clone, Debug)]
pub struct SeedSequence {
    pool: [u32; POOL_SIZE],
}

impl SeedSequence {
    /// The sequence NumPy builds from `SeedSequence(seed)` for one integer.
    pub fn new(seed: u64) -> Self {
        Self::from_words(&int_words(seed))
    }

    /// The sequence NumPy builds from `SeedSequence([a, b, ...])`: each integer
    /// contributes its little-endian 32-bit words, in order.
    pub fn from_entropy(entropy: &[u64]) -> Self {
        let words: Vec<u32> = entropy.iter().flat_map(|&v| int_words(v)).collect();
        Self::from_words(&words)
    }

    fn from_words(entropy: &[u32]) -> Self {
        let mut hash_const = INIT_A;
        let mut hashmix = |value: u32| {
            let mut v = value ^ hash_const;
            hash_const = hash_const.wrapping_mul(MULT_A);
            v = v.wrapping_mul(hash_const);
            v ^ (v >> XSHIFT)
        };
        let mix = |x: u32, y: u32| {
            let r = MIX_MULT_L.wrapping_mul(x).wrapping_sub(MIX_MULT_R.wrapping_mul(y));
            r ^ (r >> XSHIFT)
        };
        let mut pool = [0u32; POOL_SIZE];
        for (i, slot) in pool.iter_mut().enumerate() {
            *slot = hashmix(entropy.get(i).copied().unwrap_or(0));
        }
        for src in 0..POOL_SIZE {
            for dst in 0..POOL_SIZE {
                if src != dst {
                    let h = hashmix(pool[src]);
                    pool[dst] = mix(pool[dst], h);
                }
            }
        }
        for &word in entropy.iter().skip(POOL_SIZE) {
            for slot in pool.iter_mut() {
                let h = hashmix(word);
                *slot = mix(*slot, h);
            }
        }
        SeedSequence { pool }
    }

    /// `generate_state(n, np.uint64)`.
    pub fn generate_state_u64(&self, n: usize) -> Vec<u64> {
        let mut hash_const = INIT_B;
        let words: Vec<u32> = (0..2 * n)
            .map(|i| {
                let mut v = self.pool[i % POOL_SIZE] ^ hash_const;
                hash_const = hash_const.wrapping_mul(MULT_B);
                v = v.wrapping_mul(hash_const);
                v ^ (v >> XSHIFT)
            })
            .collect();
        words.chunks(2).map(|w| (w[0] as u64) | ((w[1] as u64) << 32)).collect()
    }
}

fn int_words(mut v: u64) -> Vec<u32> {
    let mut words = vec![(v & 0xffff_ffff) as u32];
    v >>= 32;
    if v > 0 {
        words.push(v as u32);
    }
    words
}

const PCG_MULT: u128 = (2_549_297_995_355_413_924u128 << 64) | 4_865_540_595_714_422_341u128;

/// PCG64 (XSL-RR 128/64), NumPy's default bit generator.
#[derive(Clone, Debug)]
pub struct Pcg64 {
    state: u128,
    inc: u128,
}

impl Pcg64 {
    /// `numpy.random.default_rng(seed)`.
    pub fn seed(seed: u64) -> Self {
        Self::from_seed_sequence(&SeedSequence::new(seed))
    }

    /// `numpy.random.default_rng([a, b, ...])`: independent streams for tuples
    /// such as (run seed, actor id, worker id, counter).
    pub fn seed_entropy(entropy: &[u64]) -> Self {
        Self::from_seed_sequence(&SeedSequence::from_entropy(entropy))
    }

    pub fn from_seed_sequence(seq: &SeedSequence) -> Self {
        let s = seq.generate_state_u64(4);
        let init_state = ((s[0] as u128) << 64) | s[1] as u128;
        let init_seq = ((s[2] as u128) << 64) | s[3] as u128;
        let mut rng = Pcg64 {
            state: 0,
            inc: (init_seq << 1) | 1,
        };
        rng.step();
        rng.state = rng.state.wrapping_add(init_state);
        rng.step();
        rng
    }

    fn step(&mut self) {
        self.state = self.state.wrapping_mul(PCG_MULT).wrapping_add(self.inc);
    }

    pub fn next_u64(&mut self) -> u64 {
        self.step();
        let s = self.state;
        let xored = ((s >> 64) as u64) ^ (s as u64);
        xored.rotate_right((s >> 122) as u32)
    }

    /// A double in [0, 1) with 53 random bits (`rng.random()`).
    pub fn next_f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0)
    }

    /// `rng.uniform(low, high)`.
    pub fn uniform(&mut self, low: f64, high: f64) -> f64 {
        low + (high - low) * self.next_f64()
    }

    /// `rng.normal(loc, scale)`.
    pub fn normal(&mut self, loc: f64, scale: f64) -> f64 {
        loc + scale * self.standard_normal()
    }

    /// `rng.standard_normal()`: the ziggurat method with 256 boxes.
    pub fn standard_normal(&mut self) -> f64 {
        let z = ziggurat();
        loop {
            let r = self.next_u64();
            let idx = (r & 0xff) as usize;
            let r = r >> 8;
            let negative = r & 1 == 1;
            let rabs = (r >> 1) & 0x000f_ffff_ffff_ffff;
            let mut x = rabs as f64 * z.w[idx];
            if negative {
                x = -x;
            }
            if rabs < z.k[idx] {
                return x; // inside the box: ~99% of draws
            }
            if idx == 0 {
                // The tail beyond R, by Marsaglia's exponential rejection.
                loop {
                    let xx = -ZIG_INV_R * (-self.next_f64()).ln_1p();
                    let yy = -(-self.next_f64()).ln_1p();
                    if yy + yy > xx * xx {
                        return if (rabs >> 8) & 1 == 1 {
                            -(ZIG_R + xx)
                        } else {
                            ZIG_R + xx
                        };
                    }
                }
            } else if (z.f[idx - 1] - z.f[idx]) * self.next_f64() + z.f[idx] < (-0.5 * x * x).exp() {
                return x;
            }
        }
    }
}

/// Right edge of the base strip of the 256-box normal ziggurat.
const ZIG_R: f64 = 3.654_152_885_361_009;
const ZIG_INV_R: f64 = 0.273_661_237_329_758_3;
/// Area of each box.
const ZIG_V: f64 = 0.004_928_673_233_99;

struct Ziggurat {
    k: [u64; 256],
    w: [f64; 256],
    f: [f64; 256],
}

fn ziggurat() -> &'static Ziggurat {
    static TABLES: OnceLock<Ziggurat> = OnceLock::new();
    TABLES.get_or_init(|| {
        let scale = 4_503_599_627_370_496.0; // 2^52: rabs has 52 bits
        let f = |x: f64| (-0.5 * x * x).exp();
        let mut z = Ziggurat {
            k: [0; 256],
            w: [0.0; 256],
            f: [0.0; 256],
        };
        let mut dn = ZIG_R;
        let mut tn = dn;
        let q = ZIG_V / f(dn);
        z.k[0] = ((dn / q) * scale) as u64;
        z.k[1] = 0;
        z.w[0] = q / scale;
        z.w[255] = dn / scale;
        z.f[0] = 1.0;
        z.f[255] = f(dn);
        for i in (1..=254).rev() {
            dn = (-2.0 * (ZIG_V / dn + f(dn)).ln()).sqrt();
            z.k[i + 1] = ((dn / tn) * scale) as u64;
            tn = dn;
            z.f[i] = f(dn);
            z.w[i] = dn / scale;
        }
        z
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Known answers printed by NumPy 2 (`default_rng(x).bit_generator.random_raw(2)`,
    /// `default_rng(5).standard_normal(3)`): multi-word entropy, a seed above
    /// 2^32, and the normal sampler.
    #[test]
    fn matches_numpy_known_answers() {
        let mut r = Pcg64::seed_entropy(&[7, 3, (1 << 40) + 5, 9, 11]);
        assert_eq!([r.next_u64(), r.next_u64()], [4502319911035606024, 8534969961961619071]);
        let mut r = Pcg64::seed((1 << 40) + 5);
        assert_eq!([r.next_u64(), r.next_u64()], [87427594128977387, 6872972437549564694]);
        // NumPy's SeedSequence pads its pool with zeros: [1, 0, 0] is seed 1.
        assert_eq!(Pcg64::seed_entropy(&[1, 0, 0]).next_u64(), 9441442522235856127);
        assert_eq!(Pcg64::seed(1).next_u64(), 9441442522235856127);
        let mut r = Pcg64::seed(5);
        let xs: Vec<f64> = (0..3).map(|_| r.standard_normal()).collect();
        for (x, want) in xs.iter().zip([-0.80193143, -1.324359, -0.24836162]) {
            assert!((x - want).abs() < 1e-8, "{xs:?}");
        }
    }

    #[test]
    fn standard_normal_moments() {
        let mut rng = Pcg64::seed(12345);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| rng.standard_normal()).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        let tail = xs.iter().filter(|x| x.abs() > ZIG_R).count();
        // standard errors: mean 0.0022, variance 0.0032
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.015, "var {var}");
        // P(|X| > 3.654) = 2.58e-4: about 52 expected; the tail branch must fire
        assert!((20..100).contains(&tail), "tail draws {tail}");
    }
}
