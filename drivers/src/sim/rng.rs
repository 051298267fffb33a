//! The simulator's single random generator: xoshiro256** (Blackman and Vigna)
//! seeded through splitmix64. Hand-rolled so that the stream is fixed by this
//! file alone (no dependency whose algorithm could change under us): the same
//! seed gives the same draws on every build.

/// xoshiro256** with splitmix64 seeding.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SimRng {
    s: [u64; 4],
}

/// One splitmix64 step; also the hash used for tissue-fixed speckle.
#[inline]
pub fn splitmix64(x: &mut u64) -> u64 {
    *x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A stateless 64-bit mix of three lattice coordinates and a key.
#[inline]
pub fn hash3(i: i64, j: i64, k: i64, key: u64) -> u64 {
    let mut h = key ^ (i as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    h = (h ^ (j as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)).rotate_left(31);
    h = (h ^ (k as u64).wrapping_mul(0x1656_67B1_9E37_79F9)).rotate_left(27);
    let mut s = h;
    splitmix64(&mut s)
}

/// Smooth value noise in [0, 1] over the plane (bilinear with a smoothstep
/// between hashed lattice values).
pub fn value_noise2(x: f64, y: f64, key: u64) -> f64 {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = (x - x0, y - y0);
    let (i, j) = (x0 as i64, y0 as i64);
    let val = |a: i64, b: i64| (hash3(a, b, 0, key) >> 40) as f64 / (1u64 << 24) as f64;
    let sx = fx * fx * (3.0 - 2.0 * fx);
    let sy = fy * fy * (3.0 - 2.0 * fy);
    let top = val(i, j) * (1.0 - sx) + val(i + 1, j) * sx;
    let bot = val(i, j + 1) * (1.0 - sx) + val(i + 1, j + 1) * sx;
    top * (1.0 - sy) + bot * sy
}

impl SimRng {
    pub fn new(seed: u64) -> SimRng {
        let mut x = seed;
        let s = [splitmix64(&mut x), splitmix64(&mut x), splitmix64(&mut x), splitmix64(&mut x)];
        SimRng { s }
    }

    #[inline]
    pub fn next_u64(&mut self) -> u64 {
        let result = self.s[1].wrapping_mul(5).rotate_left(7).wrapping_mul(9);
        let t = self.s[1] << 17;
        self.s[2] ^= self.s[0];
        self.s[3] ^= self.s[1];
        self.s[1] ^= self.s[2];
        self.s[0] ^= self.s[3];
        self.s[2] ^= t;
        self.s[3] = self.s[3].rotate_left(45);
        result
    }

    /// Uniform in [0, 1).
    #[inline]
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Standard normal (Box-Muller, one value per call).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform(); // in (0, 1]
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// Normal with standard deviation `sigma`.
    pub fn gauss(&mut self, sigma: f64) -> f64 {
        self.normal() * sigma
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_stream_and_sane_moments() {
        let mut a = SimRng::new(7);
        let mut b = SimRng::new(7);
        let mut c = SimRng::new(8);
        let xa: Vec<u64> = (0..16).map(|_| a.next_u64()).collect();
        let xb: Vec<u64> = (0..16).map(|_| b.next_u64()).collect();
        let xc: Vec<u64> = (0..16).map(|_| c.next_u64()).collect();
        assert_eq!(xa, xb);
        assert_ne!(xa, xc);
        let n = 20000;
        let v: Vec<f64> = (0..n).map(|_| a.normal()).collect();
        let mean = v.iter().sum::<f64>() / n as f64;
        let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((var - 1.0).abs() < 0.05, "var {var}");
    }
}
