//! One row's walk through a hashed lattice: the B-mode speckle (two
//! scatterer cells either side of a pixel across the slice) and the fibre
//! contrast of muscle (two fibre cells), for every pixel of the row.
//!
//! With AVX2 they run four pixels at a time: the lattice hash multiplies
//! 64-bit integers, which AVX2 has no instruction for, so the compiler
//! leaves these loops scalar; here the multiplies are built from 32-bit
//! ones (`vpmuludq`). Every integer operation is the portable loop's modulo
//! 2^64 and every float operation the portable loop's in the same order (no
//! FMA), so the bits are the same; a test compares the two on random
//! lattices, and `frames_are_the_same_with_the_avx2_and_the_portable_pixel_loops`
//! whole frames. The pixels' tissue shifts go to fixed point four at a time
//! here too. With them the B-mode frame went from 6.2 to 5.2 ms on one
//! thread (BENCHMARKS.md). The kernels enable AVX2 alone, a subset of what
//! [`super::isa::Isa::avx2`] checks.

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

#[cfg_attr(not(target_arch = "x86_64"), allow(unused_imports))]
use super::bmode::{FIX_INV, HASH_MUL, Lattice, SHIFT_ONE, fixed_shift, lattice_hash};
use super::isa::Isa;

/// A row's tissue shifts in the lattices' units ([`fixed_shift`]), and
/// whether the AVX2 walks may take them: the CPU has AVX2 and every shift
/// fits 32 bits (the walks multiply them so).
pub(super) struct Shifts<'a> {
    q: &'a [i64],
    lanes: bool,
}

fn fits_i32(v: &i64) -> bool {
    i32::try_from(*v).is_ok()
}

impl<'a> Shifts<'a> {
    /// Shifts already in fixed point, checked.
    #[cfg(test)]
    fn checked(isa: Isa, q: &'a [i64]) -> Shifts<'a> {
        Shifts { q, lanes: isa.avx2() && q.iter().all(fits_i32) }
    }
}

/// Each pixel's tissue shift into `out`, in the lattices' units; with AVX2
/// four at a time, as 32-bit truncations where they fit (the cast's value
/// there), the scalar cast where any of four does not.
pub(super) fn fixed_shifts<'a>(isa: Isa, shift_m: &[f32], out: &'a mut [i64]) -> Shifts<'a> {
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if isa.avx2() {
        // SAFETY: `Isa::avx2` only where the CPU has it.
        done = unsafe { fixed_shifts_avx2(shift_m, out) };
    }
    let _ = isa;
    for (q, &shift) in out.iter_mut().zip(shift_m).skip(done) {
        *q = fixed_shift(shift);
    }
    let out = &out[..out.len().min(shift_m.len())];
    // The truncated ones fit by construction; the cast ones are checked.
    Shifts { q: out, lanes: isa.avx2() && out[done..].iter().all(fits_i32) }
}

/// [`fixed_shifts`] for the leading multiple of four; the number done:
/// `n` when every four were truncated, fewer from the first four that were
/// cast (and the rest are then cast too).
///
/// # Safety
/// The CPU must have AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn fixed_shifts_avx2(shift_m: &[f32], out: &mut [i64]) -> usize {
    let n = shift_m.len().min(out.len()) / 4 * 4;
    for i in (0..n).step_by(4) {
        // SAFETY: i + 4 <= n, within both slices.
        let shift = unsafe { _mm_loadu_ps(shift_m.as_ptr().add(i)) };
        // (shift as f64 * SHIFT_ONE): the same two exact-then-rounded steps.
        let scaled = _mm256_mul_pd(_mm256_cvtps_pd(shift), _mm256_set1_pd(SHIFT_ONE));
        let q = _mm256_cvttpd_epi32(scaled);
        // i32::MIN is what the truncation gives out of range (and for NaN),
        // where the cast saturates instead: from there on the cast.
        if _mm_movemask_epi8(_mm_cmpeq_epi32(q, _mm_set1_epi32(i32::MIN))) != 0 {
            return i;
        }
        // SAFETY: i + 4 <= n, within `out`.
        unsafe { _mm256_storeu_si256(out.as_mut_ptr().add(i).cast(), _mm256_cvtepi32_epi64(q)) };
    }
    n
}

/// The speckle's lookup tables: standard normal quantiles by a byte (a
/// scatterer's echo, real and imaginary part), and the normalisation by the
/// position between the two cells.
pub(super) struct SpeckleTables<'a> {
    pub normal: &'a [f32; 256],
    pub inv_norm: &'a [f32; 256],
}

/// A row's walk through one hashed lattice (the speckle's scatterer cells or
/// the fibres'), with the hash's key.
pub(super) struct LatticeRow<'a> {
    pub cells: &'a Lattice,
    pub key: u64,
}

impl LatticeRow<'_> {
    /// The speckle of columns `u0 ..` into `out` (`shifts`: each pixel's
    /// tissue shift, [`fixed_shifts`]): the pixel's tissue at its undeformed
    /// place, two scatterer cells either side of it across the slice,
    /// weighted by where it lies between them.
    pub fn speckle(&self, isa: Isa, u0: usize, shifts: &Shifts, tables: &SpeckleTables, out: &mut [f32]) {
        let shift_q = shifts.q;
        let mut done = 0;
        #[cfg(target_arch = "x86_64")]
        if isa.avx2() && self.fits_avx2(shifts) {
            // SAFETY: `Isa::avx2` only where the CPU has it, and the lattice fits.
            done = unsafe { self.speckle_avx2(u0, shift_q, tables, out) };
        }
        let _ = isa;
        let (normal, inv_norm) = (tables.normal, tables.inv_norm);
        for (u, (s_out, &shift_q)) in out.iter_mut().zip(shift_q).enumerate().skip(done) {
            let (cx, cy, cz) = self.cells.at(u0 + u, shift_q);
            let fy = (cy & 0xffff_ffff) as f32 * FIX_INV;
            let (i, j, k) = (cx >> 32, cy >> 32, cz >> 32);
            let h0 = lattice_hash(i, k, j, self.key);
            let h1 = lattice_hash(i, k, j + 1, self.key);
            let echoes = [
                normal[(h0 >> 56) as usize],
                normal[(h1 >> 56) as usize],
                normal[((h0 >> 48) & 0xff) as usize],
                normal[((h1 >> 48) & 0xff) as usize],
            ];
            let (w0, w1) = (1.0 - fy, fy);
            let re = w0 * echoes[0] + w1 * echoes[1];
            let im = w0 * echoes[2] + w1 * echoes[3];
            *s_out = (re * re + im * im).sqrt() * inv_norm[((cy >> 24) & 0xff) as usize];
        }
    }

    /// The fibre contrast of columns `u0 ..` into `out`, as [`Self::speckle`]:
    /// fibre bundles are sparse bright dots in a cross-section, long along
    /// the leg (interpolated along it); `striation` is the tissue's.
    pub fn fibres(&self, isa: Isa, u0: usize, shifts: &Shifts, striation: f32, out: &mut [f32]) {
        let shift_q = shifts.q;
        let mut done = 0;
        #[cfg(target_arch = "x86_64")]
        if isa.avx2() && self.fits_avx2(shifts) {
            // SAFETY: as the speckle's.
            done = unsafe { self.fibres_avx2(u0, shift_q, striation, out) };
        }
        let _ = isa;
        for (u, (f_out, &shift_q)) in out.iter_mut().zip(shift_q).enumerate().skip(done) {
            let (bx, by, bz) = self.cells.at(u0 + u, shift_q);
            let fb = (by & 0xffff_ffff) as f32 * FIX_INV;
            let (jx, jy, jz) = (bx >> 32, by >> 32, bz >> 32);
            let unit = |h: u64| (h >> 40) as f32 * (1.0 / (1u64 << 24) as f32);
            let [f0, f1] = [unit(lattice_hash(jx, jz, jy, self.key)), unit(lattice_hash(jx, jz, jy + 1, self.key))];
            let f = f0 + (f1 - f0) * fb;
            *f_out = 1.0 + striation * (0.55 + 2.25 * f * f * f * f - 1.0);
        }
    }

    /// Whether the AVX2 walks may run on this lattice and these shifts: the
    /// shift steps too must fit 32 bits, for a 32-bit multiply.
    fn fits_avx2(&self, shifts: &Shifts) -> bool {
        shifts.lanes && self.cells.per_shift.iter().all(fits_i32)
    }

    /// [`Self::speckle`] for the leading multiple of four of `shift_q`; the
    /// number done.
    ///
    /// # Safety
    /// The CPU must have AVX2 ([`super::isa::Isa::avx2`]), and
    /// [`Self::fits_avx2`] must hold.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn speckle_avx2(&self, u0: usize, shift_q: &[i64], tables: &SpeckleTables, out: &mut [f32]) -> usize {
        let (normal, inv_norm) = (tables.normal, tables.inv_norm);
        let one = _mm_set1_ps(1.0);
        self.walk(u0, shift_q, out, |h0, h1, cy| {
            // The tables are read lane by lane: on this machine's CPU (AMD
            // EPYC) gathers were slower than the scalar loop.
            let (h0, h1, ny) = (lanes(h0), lanes(h1), lanes(cy));
            let look = |table: &[f32; 256], f: &dyn Fn(usize) -> usize| {
                let v = [table[f(0)], table[f(1)], table[f(2)], table[f(3)]];
                // SAFETY: `v` holds the 16 bytes loaded.
                unsafe { _mm_loadu_ps(v.as_ptr()) }
            };
            let e0 = look(normal, &|l| (h0[l] >> 56) as usize);
            let e1 = look(normal, &|l| (h1[l] >> 56) as usize);
            let e2 = look(normal, &|l| ((h0[l] >> 48) & 0xff) as usize);
            let e3 = look(normal, &|l| ((h1[l] >> 48) & 0xff) as usize);
            let norm = look(inv_norm, &|l| ((ny[l] >> 24) & 0xff) as usize);
            let fy = fraction(cy);
            let w0 = _mm_sub_ps(one, fy);
            let re = _mm_add_ps(_mm_mul_ps(w0, e0), _mm_mul_ps(fy, e1));
            let im = _mm_add_ps(_mm_mul_ps(w0, e2), _mm_mul_ps(fy, e3));
            _mm_mul_ps(_mm_sqrt_ps(_mm_add_ps(_mm_mul_ps(re, re), _mm_mul_ps(im, im))), norm)
        })
    }

    /// [`Self::fibres`] as [`Self::speckle_avx2`].
    ///
    /// # Safety
    /// As [`Self::speckle_avx2`].
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn fibres_avx2(&self, u0: usize, shift_q: &[i64], striation: f32, out: &mut [f32]) -> usize {
        let per_unit = _mm_set1_ps(1.0 / (1u64 << 24) as f32);
        let (one, base, gain, striation) =
            (_mm_set1_ps(1.0), _mm_set1_ps(0.55), _mm_set1_ps(2.25), _mm_set1_ps(striation));
        self.walk(u0, shift_q, out, |h0, h1, by| {
            // (h >> 40) as f32: 24 bits, exact from an i32.
            let unit = |h| _mm_mul_ps(_mm_cvtepi32_ps(low_dwords(_mm256_srli_epi64::<40>(h))), per_unit);
            let (f0, f1) = (unit(h0), unit(h1));
            let f = _mm_add_ps(f0, _mm_mul_ps(_mm_sub_ps(f1, f0), fraction(by)));
            // 0.55 + 2.25 f f f f - 1, left to right.
            let f4 = _mm_mul_ps(_mm_mul_ps(_mm_mul_ps(_mm_mul_ps(gain, f), f), f), f);
            let contrast = _mm_sub_ps(_mm_add_ps(base, f4), one);
            _mm_add_ps(one, _mm_mul_ps(striation, contrast))
        })
    }

    /// Columns `u0 ..` four at a time: each pixel's cell coordinates
    /// (`Lattice::at`), the hashes of its two cells across the slice
    /// (`lattice_hash(i, k, j)` and `(i, k, j + 1)`), and `value(h0, h1, y)`
    /// (y the coordinate across the slice) stored to `out`.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    fn walk(
        &self,
        u0: usize,
        shift_q: &[i64],
        out: &mut [f32],
        mut value: impl FnMut(__m256i, __m256i, __m256i) -> __m128,
    ) -> usize {
        let n = shift_q.len().min(out.len()) / 4 * 4;
        let c = self.cells;
        let u = u0 as i64;
        // Columns u .. u + 3 before the shift: base + step * u, which is
        // what `Lattice::at` sums, modulo 2^64.
        let start = |k: usize| {
            let at = |d: i64| c.base[k].wrapping_add(c.per_column[k].wrapping_mul(u + d));
            _mm256_set_epi64x(at(3), at(2), at(1), at(0))
        };
        let step = |k: usize| _mm256_set1_epi64x(c.per_column[k].wrapping_mul(4));
        let (mut pos_x, mut pos_y, mut pos_z) = (start(0), start(1), start(2));
        let (step_x, step_y, step_z) = (step(0), step(1), step(2));
        let per_shift = |k: usize| _mm256_set1_epi64x(c.per_shift[k]);
        let (ps_x, ps_y, ps_z) = (per_shift(0), per_shift(1), per_shift(2));
        let key = _mm256_set1_epi64x(self.key as i64);
        let c3 = _mm256_set1_epi64x(HASH_MUL[2] as i64);
        for i in (0..n).step_by(4) {
            // SAFETY: i + 4 <= n <= shift_q.len().
            let sq = unsafe { _mm256_loadu_si256(shift_q.as_ptr().add(i).cast()) };
            // The shifts and steps fit 32 bits (`fits_avx2`): a signed
            // 32-bit multiply gives the exact 64-bit product.
            let cx = _mm256_sub_epi64(pos_x, _mm256_mul_epi32(ps_x, sq));
            let cy = _mm256_sub_epi64(pos_y, _mm256_mul_epi32(ps_y, sq));
            let cz = _mm256_sub_epi64(pos_z, _mm256_mul_epi32(ps_z, sq));
            pos_x = _mm256_add_epi64(pos_x, step_x);
            pos_y = _mm256_add_epi64(pos_y, step_y);
            pos_z = _mm256_add_epi64(pos_z, step_z);
            // (j + 1) c = j c + c modulo 2^64.
            let shared = _mm256_xor_si256(
                _mm256_xor_si256(mul_const(cell(cx), HASH_MUL[0]), mul_const(cell(cz), HASH_MUL[1])),
                key,
            );
            let jc = mul_const(cell(cy), HASH_MUL[2]);
            let h0 = finish(_mm256_xor_si256(shared, jc));
            let h1 = finish(_mm256_xor_si256(shared, _mm256_add_epi64(jc, c3)));
            let v = value(h0, h1, cy);
            // SAFETY: i + 4 <= n <= out.len().
            unsafe { _mm_storeu_ps(out.as_mut_ptr().add(i), v) };
        }
        n
    }
}

/// The four 64-bit lanes of `v`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn lanes(v: __m256i) -> [u64; 4] {
    let mut a = [0u64; 4];
    // SAFETY: `a` holds the 32 bytes stored.
    unsafe { _mm256_storeu_si256(a.as_mut_ptr().cast(), v) };
    a
}

/// The low dwords of four 64-bit lanes, packed.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn low_dwords(v: __m256i) -> __m128i {
    _mm256_castsi256_si128(_mm256_permutevar8x32_epi32(v, _mm256_setr_epi32(0, 2, 4, 6, 0, 2, 4, 6)))
}

/// `(x & 0xffff_ffff) as f32 * FIX_INV`, the position inside a 32.32 cell:
/// the low dword as an unsigned, in two exact halves whose sum rounds once,
/// as the cast does.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn fraction(x: __m256i) -> __m128 {
    let low = low_dwords(x);
    let hi = _mm_cvtepi32_ps(_mm_srli_epi32::<16>(low));
    let lo = _mm_cvtepi32_ps(_mm_and_si128(low, _mm_set1_epi32(0xffff)));
    _mm_mul_ps(_mm_add_ps(_mm_mul_ps(hi, _mm_set1_ps(65536.0)), lo), _mm_set1_ps(FIX_INV))
}

/// The cell index of four 32.32 fixed-point coordinates: `x >> 32`, sign
/// extended (AVX2 has no 64-bit arithmetic shift: the high dwords take the
/// sign of the dword that moved down).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn cell(x: __m256i) -> __m256i {
    _mm256_blend_epi32::<0b1010_1010>(_mm256_srli_epi64::<32>(x), _mm256_srai_epi32::<31>(x))
}

/// `a * m` modulo 2^64 in each lane, from three 32 x 32 -> 64-bit multiplies.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn mul_const(a: __m256i, m: u64) -> __m256i {
    let m_lo = _mm256_set1_epi64x((m & 0xffff_ffff) as i64);
    let m_hi = _mm256_set1_epi64x((m >> 32) as i64);
    let low = _mm256_mul_epu32(a, m_lo);
    let cross = _mm256_add_epi64(_mm256_mul_epu32(_mm256_srli_epi64::<32>(a), m_lo), _mm256_mul_epu32(a, m_hi));
    _mm256_add_epi64(low, _mm256_slli_epi64::<32>(cross))
}

/// The last round of `lattice_hash`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn finish(h: __m256i) -> __m256i {
    let h = _mm256_xor_si256(h, _mm256_srli_epi64::<29>(h));
    let h = mul_const(h, HASH_MUL[3]);
    _mm256_xor_si256(h, _mm256_srli_epi64::<32>(h))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::rng::SimRng;

    /// Random lattices (cells either side of 0, steps of any size, shifts
    /// up the beam and down) and row lengths that leave a tail: the AVX2
    /// walks give the portable loops' bits.
    #[test]
    fn the_avx2_walks_give_the_portable_bits() {
        if !Isa::detect().avx2() {
            return;
        }
        let mut rng = SimRng::new(7);
        let mut any = |scale: f64| ((rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0) * scale;
        let normal: [f32; 256] = std::array::from_fn(|i| (i as f32 - 127.5) / 50.0);
        let inv_norm: [f32; 256] = std::array::from_fn(|i| 1.0 + i as f32 / 300.0);
        let tables = SpeckleTables { normal: &normal, inv_norm: &inv_norm };
        for case in 0..200 {
            let fix = |x: f64| (x * 4_294_967_296.0) as i64;
            let cells = Lattice {
                base: [fix(any(3e4)), fix(any(3e4)), fix(any(3e4))],
                per_column: [fix(any(2.0)), fix(any(2.0)), fix(any(2.0))],
                per_shift: [any(2e6) as i64, any(2e6) as i64, any(2e6) as i64],
            };
            let n = 1 + case % 37;
            let shift_q: Vec<i64> = (0..n).map(|_| any(2e6) as i64).collect();
            let row = LatticeRow { cells: &cells, key: case as u64 * 0x9E37_79B9 };
            let u0 = case * 4;
            for fibres in [false, true] {
                let (mut simd, mut portable) = (vec![0f32; n], vec![0f32; n]);
                if fibres {
                    row.fibres(Isa::detect(), u0, &Shifts::checked(Isa::detect(), &shift_q), 0.7, &mut simd);
                    row.fibres(Isa::portable(), u0, &Shifts::checked(Isa::portable(), &shift_q), 0.7, &mut portable);
                } else {
                    row.speckle(Isa::detect(), u0, &Shifts::checked(Isa::detect(), &shift_q), &tables, &mut simd);
                    let portable_shifts = Shifts::checked(Isa::portable(), &shift_q);
                    row.speckle(Isa::portable(), u0, &portable_shifts, &tables, &mut portable);
                }
                let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&simd), bits(&portable), "case {case}, fibres {fibres}");
            }
        }
    }

    /// Shifts of every size, NaN and the edges of i32 included: the lanes
    /// give the cast's values.
    #[test]
    fn the_avx2_fixed_shifts_are_the_casts() {
        let edge = i32::MIN as f32 / SHIFT_ONE as f32;
        let mut shifts: Vec<f32> = vec![0.0, -0.0, 1e-9, -1e-9, 0.01, -0.02, 127.9, -127.9, 128.0, edge, -edge];
        shifts.extend([f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 1e30, -1e30, 3e-3]);
        let mut rng = SimRng::new(3);
        shifts.extend((0..203).map(|_| ((rng.next_u64() >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 0.05));
        let (mut simd, mut cast) = (vec![0i64; shifts.len()], vec![0i64; shifts.len()]);
        let lanes = fixed_shifts(Isa::detect(), &shifts, &mut simd).lanes;
        assert!(!fixed_shifts(Isa::portable(), &shifts, &mut cast).lanes);
        assert_eq!(simd, cast);
        assert_eq!(cast[0], 0);
        assert_eq!(cast[4], fixed_shift(0.01));
        // Out of 32 bits (128 m, 1e30, the infinities): not for the lanes.
        assert!(!lanes);
        // In range, every one truncated: for the lanes where the CPU has them.
        let small: Vec<f32> = shifts.iter().copied().filter(|s| s.abs() < 0.05).collect();
        let mut q = vec![0i64; small.len()];
        assert_eq!(fixed_shifts(Isa::detect(), &small, &mut q).lanes, Isa::detect().avx2());
    }
}
