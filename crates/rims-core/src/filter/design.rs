//! Butterworth design as second-order sections, faithful to
//! `scipy.signal.butter(order, edges, btype, fs=fs, output='sos')`.
//!
//! The steps are scipy's, re-derived: analog prototype (`buttap`), frequency transform in the
//! prewarped domain with scipy's internal normalisation `fs = 2` (`lp2lp_zpk`, `lp2hp_zpk`,
//! `lp2bp_zpk`, `lp2bs_zpk`), bilinear transform (`bilinear_zpk`), then pairing into sections
//! (`zpk2sos` with `pairing='nearest'`): the poles closest to the unit circle go last, each
//! paired with its nearest zero, and the overall gain multiplies section 0's numerator.
//! Design allocates; it is done once, outside any per-sample loop.

use super::FilterError;
use nalgebra::Complex;
use std::f64::consts::PI;

type C64 = Complex<f64>;

/// Highest supported prototype order (band filters have twice this total order).
pub const MAX_ORDER: usize = 8;

/// Butterworth filter type (`btype` in scipy).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum FilterKind {
    /// Pass below one edge.
    Lowpass,
    /// Pass above one edge.
    Highpass,
    /// Pass between two edges.
    Bandpass,
    /// Stop between two edges.
    Bandstop,
}

impl FilterKind {
    /// Number of band edges this type takes (1 or 2).
    pub fn edge_count(self) -> usize {
        match self {
            FilterKind::Lowpass | FilterKind::Highpass => 1,
            FilterKind::Bandpass | FilterKind::Bandstop => 2,
        }
    }

    /// scipy's name for the type (`"lowpass"`, …).
    pub fn name(self) -> &'static str {
        match self {
            FilterKind::Lowpass => "lowpass",
            FilterKind::Highpass => "highpass",
            FilterKind::Bandpass => "bandpass",
            FilterKind::Bandstop => "bandstop",
        }
    }
}

impl std::str::FromStr for FilterKind {
    type Err = FilterError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "lowpass" | "low" | "lp" => Ok(FilterKind::Lowpass),
            "highpass" | "high" | "hp" => Ok(FilterKind::Highpass),
            "bandpass" | "bp" => Ok(FilterKind::Bandpass),
            "bandstop" | "bs" | "notch" => Ok(FilterKind::Bandstop),
            other => Err(FilterError::UnknownKind(other.to_string())),
        }
    }
}

/// One second-order section in scipy's layout `[b0, b1, b2, a0, a1, a2]` (`a0 = 1`).
pub type Section = [f64; 6];

/// A cascade of second-order sections (scipy's `sos` array), fixed coefficients.
#[derive(Clone, Debug, PartialEq)]
pub struct Sos {
    /// The sections, applied in order; section 0 carries the overall gain.
    pub sections: Vec<Section>,
}

/// Zeros, poles and gain of a filter.
#[derive(Clone, Debug, PartialEq)]
pub struct Zpk {
    /// Zeros.
    pub zeros: Vec<C64>,
    /// Poles.
    pub poles: Vec<C64>,
    /// Gain.
    pub gain: f64,
}

/// Check order, sample rate and edges the way the CLI and the library both need.
pub fn validate(
    order: usize,
    kind: FilterKind,
    edges_hz: &[f64],
    fs_hz: f64,
) -> Result<(), FilterError> {
    if order == 0 || order > MAX_ORDER {
        return Err(FilterError::Order { order });
    }
    if !(fs_hz.is_finite() && fs_hz > 0.0) {
        return Err(FilterError::SampleRate { fs_hz });
    }
    if edges_hz.len() != kind.edge_count() {
        return Err(FilterError::EdgeCount {
            kind: kind.name(),
            expected: kind.edge_count(),
            got: edges_hz.len(),
        });
    }
    let nyquist_hz = fs_hz / 2.0;
    for &e in edges_hz {
        if !(e.is_finite() && e > 0.0 && e < nyquist_hz) {
            return Err(FilterError::Edge {
                edge_hz: e,
                nyquist_hz,
            });
        }
    }
    if edges_hz.len() == 2 && edges_hz[0] >= edges_hz[1] {
        return Err(FilterError::BandOrder {
            low_hz: edges_hz[0],
            high_hz: edges_hz[1],
        });
    }
    Ok(())
}

/// Butterworth design as zeros, poles and gain of the digital filter (scipy's
/// `butter(..., output='zpk')`).
pub fn butter_zpk(
    order: usize,
    kind: FilterKind,
    edges_hz: &[f64],
    fs_hz: f64,
) -> Result<Zpk, FilterError> {
    validate(order, kind, edges_hz, fs_hz)?;
    // Normalise to Nyquist (scipy: Wn = 2*Wn/fs), then prewarp with fs = 2.
    let warped: Vec<f64> = edges_hz
        .iter()
        .map(|&e| {
            let wn = 2.0 * e / fs_hz;
            2.0 * 2.0 * (PI * wn / 2.0).tan()
        })
        .collect();
    let proto = buttap(order);
    let analog = match kind {
        FilterKind::Lowpass => lp2lp(&proto, warped[0]),
        FilterKind::Highpass => lp2hp(&proto, warped[0]),
        FilterKind::Bandpass => {
            let bw = warped[1] - warped[0];
            let wo = (warped[0] * warped[1]).sqrt();
            lp2bp(&proto, wo, bw)
        }
        FilterKind::Bandstop => {
            let bw = warped[1] - warped[0];
            let wo = (warped[0] * warped[1]).sqrt();
            lp2bs(&proto, wo, bw)
        }
    };
    Ok(bilinear(&analog, 2.0))
}

/// Butterworth design as second-order sections, like
/// `scipy.signal.butter(order, edges_hz, kind, fs=fs_hz, output='sos')`.
///
/// `edges_hz` holds one edge (lowpass, highpass) or `[low, high]` (bandpass, bandstop), each
/// strictly between 0 and the Nyquist frequency; `order` is the prototype order 1..=8.
pub fn butter_sos(
    order: usize,
    kind: FilterKind,
    edges_hz: &[f64],
    fs_hz: f64,
) -> Result<Sos, FilterError> {
    let zpk = butter_zpk(order, kind, edges_hz, fs_hz)?;
    Ok(zpk2sos(&zpk))
}

/// Analog Butterworth prototype, cutoff 1 rad/s: poles `-exp(iπm/(2N))`, `m = -N+1, -N+3, …, N-1`.
pub fn buttap(order: usize) -> Zpk {
    let n = order as i64;
    let poles = (0..order)
        .map(|i| {
            let m = (-n + 1 + 2 * i as i64) as f64;
            -C64::new(0.0, PI * m / (2.0 * order as f64)).exp()
        })
        .collect();
    Zpk {
        zeros: Vec::new(),
        poles,
        gain: 1.0,
    }
}

fn prod(v: &[C64]) -> C64 {
    v.iter().fold(C64::new(1.0, 0.0), |acc, &x| acc * x)
}

fn lp2lp(p: &Zpk, wo: f64) -> Zpk {
    let degree = p.poles.len() - p.zeros.len();
    Zpk {
        zeros: p.zeros.iter().map(|&z| z * wo).collect(),
        poles: p.poles.iter().map(|&x| x * wo).collect(),
        gain: p.gain * wo.powi(degree as i32),
    }
}

fn neg(v: &[C64]) -> Vec<C64> {
    v.iter().map(|&x| -x).collect()
}

fn lp2hp(p: &Zpk, wo: f64) -> Zpk {
    let degree = p.poles.len() - p.zeros.len();
    let mut zeros: Vec<C64> = p.zeros.iter().map(|&z| C64::new(wo, 0.0) / z).collect();
    zeros.extend(std::iter::repeat_n(C64::new(0.0, 0.0), degree));
    Zpk {
        zeros,
        poles: p.poles.iter().map(|&x| C64::new(wo, 0.0) / x).collect(),
        gain: p.gain * (prod(&neg(&p.zeros)) / prod(&neg(&p.poles))).re,
    }
}

fn shift_pairs(v: &[C64], wo: f64) -> Vec<C64> {
    let wo2 = C64::new(wo * wo, 0.0);
    let root: Vec<C64> = v.iter().map(|&x| (x * x - wo2).sqrt()).collect();
    let mut out: Vec<C64> = v.iter().zip(&root).map(|(&x, &r)| x + r).collect();
    out.extend(v.iter().zip(&root).map(|(&x, &r)| x - r));
    out
}

fn lp2bp(p: &Zpk, wo: f64, bw: f64) -> Zpk {
    let degree = p.poles.len() - p.zeros.len();
    let z_lp: Vec<C64> = p.zeros.iter().map(|&z| z * bw / 2.0).collect();
    let p_lp: Vec<C64> = p.poles.iter().map(|&x| x * bw / 2.0).collect();
    let mut zeros = shift_pairs(&z_lp, wo);
    zeros.extend(std::iter::repeat_n(C64::new(0.0, 0.0), degree));
    Zpk {
        zeros,
        poles: shift_pairs(&p_lp, wo),
        gain: p.gain * bw.powi(degree as i32),
    }
}

fn lp2bs(p: &Zpk, wo: f64, bw: f64) -> Zpk {
    let degree = p.poles.len() - p.zeros.len();
    let half = C64::new(bw / 2.0, 0.0);
    let z_hp: Vec<C64> = p.zeros.iter().map(|&z| half / z).collect();
    let p_hp: Vec<C64> = p.poles.iter().map(|&x| half / x).collect();
    let mut zeros = shift_pairs(&z_hp, wo);
    zeros.extend(std::iter::repeat_n(C64::new(0.0, wo), degree));
    zeros.extend(std::iter::repeat_n(C64::new(0.0, -wo), degree));
    Zpk {
        zeros,
        poles: shift_pairs(&p_hp, wo),
        gain: p.gain * (prod(&neg(&p.zeros)) / prod(&neg(&p.poles))).re,
    }
}

fn bilinear(a: &Zpk, fs: f64) -> Zpk {
    let degree = a.poles.len() - a.zeros.len();
    let fs2 = C64::new(2.0 * fs, 0.0);
    let mut zeros: Vec<C64> = a.zeros.iter().map(|&z| (fs2 + z) / (fs2 - z)).collect();
    zeros.extend(std::iter::repeat_n(C64::new(-1.0, 0.0), degree));
    let poles = a.poles.iter().map(|&x| (fs2 + x) / (fs2 - x)).collect();
    let num: Vec<C64> = a.zeros.iter().map(|&z| fs2 - z).collect();
    let den: Vec<C64> = a.poles.iter().map(|&x| fs2 - x).collect();
    Zpk {
        zeros,
        poles,
        gain: a.gain * (prod(&num) / prod(&den)).re,
    }
}

/// scipy's `_cplxreal`: one representative (positive imaginary part) of each conjugate pair,
/// then the real values; sorted the way scipy sorts them.
fn cplxreal(v: &[C64]) -> (Vec<C64>, Vec<f64>) {
    if v.is_empty() {
        return (Vec::new(), Vec::new());
    }
    let tol = 100.0 * f64::EPSILON;
    let mut z = v.to_vec();
    // lexsort((|imag|, real)): primary key real part, secondary |imag|; stable.
    z.sort_by(|a, b| {
        a.re.partial_cmp(&b.re)
            .unwrap_or(std::cmp::Ordering::Equal)
            .then(
                a.im.abs()
                    .partial_cmp(&b.im.abs())
                    .unwrap_or(std::cmp::Ordering::Equal),
            )
    });
    let is_real = |x: &C64| x.im.abs() <= tol * x.norm();
    let reals: Vec<f64> = z.iter().filter(|x| is_real(x)).map(|x| x.re).collect();
    let cplx: Vec<C64> = z.into_iter().filter(|x| !is_real(x)).collect();
    let mut zp: Vec<C64> = cplx.iter().copied().filter(|x| x.im > 0.0).collect();
    let mut zn: Vec<C64> = cplx.iter().copied().filter(|x| x.im < 0.0).collect();
    debug_assert_eq!(zp.len(), zn.len(), "unpaired complex value");
    // Runs of (approximately) equal real part are sorted by |imag|.
    let n = zp.len();
    let mut start = 0;
    while start < n {
        let mut stop = start;
        while stop + 1 < n && zp[stop + 1].re - zp[stop].re <= tol * zp[stop].norm() {
            stop += 1;
        }
        if stop > start {
            let by_imag = |a: &C64, b: &C64| {
                a.im.abs()
                    .partial_cmp(&b.im.abs())
                    .unwrap_or(std::cmp::Ordering::Equal)
            };
            zp[start..=stop].sort_by(by_imag);
            zn[start..=stop].sort_by(by_imag);
        }
        start = stop + 1;
    }
    let zc = zp
        .iter()
        .zip(&zn)
        .map(|(&p, &q)| (p + q.conj()) / 2.0)
        .collect();
    (zc, reals)
}

/// Distance of a pole from the unit circle (scipy's `idx_worst` key for digital filters).
fn worst_idx(p: &[C64]) -> usize {
    let mut best = 0;
    let mut best_d = f64::INFINITY;
    for (i, x) in p.iter().enumerate() {
        let d = (1.0 - x.norm()).abs();
        if d < best_d {
            best_d = d;
            best = i;
        }
    }
    best
}

#[derive(Clone, Copy, PartialEq)]
enum Which {
    Real,
    Complex,
    Any,
}

fn is_real(x: C64) -> bool {
    x.im == 0.0
}

/// scipy's `_nearest_real_complex_idx`: the nearest element of the requested kind (stable).
fn nearest_idx(from: &[C64], to: C64, which: Which) -> usize {
    let mut order: Vec<usize> = (0..from.len()).collect();
    order.sort_by(|&a, &b| {
        (from[a] - to)
            .norm()
            .partial_cmp(&(from[b] - to).norm())
            .unwrap_or(std::cmp::Ordering::Equal)
    });
    order
        .into_iter()
        .find(|&i| match which {
            Which::Any => true,
            Which::Real => is_real(from[i]),
            Which::Complex => !is_real(from[i]),
        })
        .expect("zpk2sos: no zero of the requested kind left")
}

/// Monic polynomial coefficients from up to two roots (numpy's `poly`, real part).
fn poly2(roots: &[C64]) -> [f64; 3] {
    match roots {
        [] => [0.0, 0.0, 1.0],
        [r] => [0.0, 1.0, -r.re],
        [r1, r2] => {
            let s = -(*r1 + *r2);
            let p = *r1 * *r2;
            [1.0, s.re, p.re]
        }
        _ => unreachable!("a section has at most two roots"),
    }
}

fn single_section(z: &[C64], p: &[C64]) -> Section {
    // zpk2tf places b and a right-aligned in the section.
    let b = poly2(z);
    let a = poly2(p);
    let bb = if z.len() == 1 { [0.0, b[1], b[2]] } else { b };
    let aa = if p.len() == 1 { [0.0, a[1], a[2]] } else { a };
    // For two-root polynomials the leading 1 sits in position 0; for one root, position 1.
    [bb[0], bb[1], bb[2], aa[0], aa[1], aa[2]]
}

/// scipy's `zpk2sos(z, p, k, pairing='nearest')` for a digital filter.
pub fn zpk2sos(zpk: &Zpk) -> Sos {
    let mut z = zpk.zeros.clone();
    let mut p = zpk.poles.clone();
    let k = zpk.gain;
    if z.is_empty() && p.is_empty() {
        return Sos {
            sections: vec![[k, 0.0, 0.0, 1.0, 0.0, 0.0]],
        };
    }
    let zero = C64::new(0.0, 0.0);
    while p.len() < z.len() {
        p.push(zero);
    }
    while z.len() < p.len() {
        z.push(zero);
    }
    let n_sections = p.len().div_ceil(2);
    if p.len() % 2 == 1 {
        p.push(zero);
        z.push(zero);
    }
    let (zc, zr) = cplxreal(&z);
    let mut z: Vec<C64> = zc
        .into_iter()
        .chain(zr.into_iter().map(|r| C64::new(r, 0.0)))
        .collect();
    let (pc, pr) = cplxreal(&p);
    let mut p: Vec<C64> = pc
        .into_iter()
        .chain(pr.into_iter().map(|r| C64::new(r, 0.0)))
        .collect();

    let mut sections = vec![[0.0; 6]; n_sections];
    for si in (0..n_sections).rev() {
        let p1 = p.remove(worst_idx(&p));
        let n_real_p = p.iter().filter(|x| is_real(**x)).count();
        let n_real_z = z.iter().filter(|x| is_real(**x)).count();
        if is_real(p1) && n_real_p == 0 {
            // Last remaining real pole: pair with the nearest real zero, padded with 0.
            let z1 = z.remove(nearest_idx(&z, p1, Which::Real));
            sections[si] = single_section(&[z1, zero], &[p1, zero]);
        } else if p.len() + 1 == z.len() && !is_real(p1) && n_real_p == 1 && n_real_z == 1 {
            // One real pole and one real zero left: this complex pole takes a complex zero.
            let z1 = z.remove(nearest_idx(&z, p1, Which::Complex));
            sections[si] = single_section(&[z1, z1.conj()], &[p1, p1.conj()]);
        } else {
            let p2 = if is_real(p1) {
                let real_idx: Vec<usize> = (0..p.len()).filter(|&i| is_real(p[i])).collect();
                let reals: Vec<C64> = real_idx.iter().map(|&i| p[i]).collect();
                p.remove(real_idx[worst_idx(&reals)])
            } else {
                p1.conj()
            };
            if z.is_empty() {
                sections[si] = single_section(&[], &[p1, p2]);
            } else {
                let z1 = z.remove(nearest_idx(&z, p1, Which::Any));
                if !is_real(z1) {
                    sections[si] = single_section(&[z1, z1.conj()], &[p1, p2]);
                } else if !z.is_empty() {
                    let z2 = z.remove(nearest_idx(&z, p1, Which::Real));
                    sections[si] = single_section(&[z1, z2], &[p1, p2]);
                } else {
                    sections[si] = single_section(&[z1], &[p1, p2]);
                }
            }
        }
    }
    for c in &mut sections[0][..3] {
        *c *= k;
    }
    Sos { sections }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * a.abs().max(b.abs()).max(1e-300)
    }

    #[test]
    fn lowpass_order2_matches_closed_form() {
        // butter(2, 10, fs=100, output='sos') closed form via the bilinear transform.
        let sos = butter_sos(2, FilterKind::Lowpass, &[10.0], 100.0).unwrap();
        assert_eq!(sos.sections.len(), 1);
        let k = (PI * 10.0 / 100.0).tan();
        let norm = 1.0 + std::f64::consts::SQRT_2 * k + k * k;
        let b0 = k * k / norm;
        let a1 = 2.0 * (k * k - 1.0) / norm;
        let a2 = (1.0 - std::f64::consts::SQRT_2 * k + k * k) / norm;
        let s = sos.sections[0];
        assert!(close(s[0], b0, 1e-13) && close(s[1], 2.0 * b0, 1e-13));
        assert!(close(s[2], b0, 1e-13) && s[3] == 1.0);
        assert!(close(s[4], a1, 1e-13) && close(s[5], a2, 1e-13));
    }

    #[test]
    fn odd_order_pairs_like_scipy() {
        // scipy: butter(3, 5, fs=100, output='sos') has the real pole (with 0) and both zeros
        // at -1 in section 0, the complex pair with the zeros at 0 and -1 in section 1.
        let sos = butter_sos(3, FilterKind::Lowpass, &[5.0], 100.0).unwrap();
        assert_eq!(sos.sections.len(), 2);
        let [s0, s1] = [sos.sections[0], sos.sections[1]];
        assert!(close(s0[1], 2.0 * s0[0], 1e-14) && close(s0[2], s0[0], 1e-14));
        assert_eq!(s0[5], 0.0);
        assert!(close(s0[4], -0.726542528005361, 1e-13));
        assert_eq!([s1[0], s1[1], s1[2].abs()], [1.0, 1.0, 0.0]);
        assert!(close(s1[4], -1.647552215703991, 1e-13));
    }

    #[test]
    fn bandstop_sections_have_zeros_on_the_centre() {
        let sos = butter_sos(4, FilterKind::Bandstop, &[0.8, 1.25], 100.0).unwrap();
        assert_eq!(sos.sections.len(), 4);
        for s in &sos.sections {
            // zeros e^{±jω0}: b = b0 [1, -2cos ω0, 1]
            assert!(close(s[2], s[0], 1e-12));
            assert!(s[1] / s[0] < -1.99 && s[1] / s[0] > -2.0);
        }
    }

    #[test]
    fn invalid_inputs_are_errors() {
        assert!(butter_sos(0, FilterKind::Lowpass, &[1.0], 100.0).is_err());
        assert!(butter_sos(9, FilterKind::Lowpass, &[1.0], 100.0).is_err());
        assert!(butter_sos(2, FilterKind::Lowpass, &[50.0], 100.0).is_err());
        assert!(butter_sos(2, FilterKind::Lowpass, &[1.0, 2.0], 100.0).is_err());
        assert!(butter_sos(2, FilterKind::Bandstop, &[2.0, 1.0], 100.0).is_err());
        assert!(butter_sos(2, FilterKind::Bandstop, &[1.0, 2.0], 0.0).is_err());
        assert!(butter_sos(2, FilterKind::Bandstop, &[f64::NAN, 2.0], 100.0).is_err());
    }
}
