//! A smooth closed curve through the defect contour: periodic Fourier series, so the curve closes
//! with no kink (the seed's degree-14 polynomial in theta does not).
//!
//! The contour's best-fit plane (PCA) gives a centroid, a normal and in-plane axes. When the contour
//! is star-shaped about its centroid (its polar angle increases monotonically along it), the radius
//! and the height above the plane are fitted as Fourier series in the polar angle theta: the
//! seed's cylindrical coordinates (theta, r, h), made periodic. Otherwise (a concave, bean-shaped
//! outline whose rays from the centroid cross it twice), the three coordinates are fitted as Fourier
//! series in the normalized arc length, which is periodic too.
//!
//! The order `K` (harmonics 0..=K) is chosen by generalized cross-validation,
//! `GCV(K) = N RSS / (N - (2K + 1))²`, minimized over `1 <= K <= min(40, N / 6)`: it trades the
//! residual against the number of coefficients without a noise level given in advance.

use nalgebra::{DMatrix, DVector, Point3, Vector3};
use rayon::prelude::*;
use serde::Serialize;

/// How the curve is parametrized.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum Parametrization {
    /// Radius and height as functions of the polar angle about the centroid.
    PolarAngle,
    /// x, y, z as functions of the normalized arc length.
    ArcLength,
}

/// A fitted closed curve.
#[derive(Debug, Clone, Serialize)]
pub struct ClosedCurve {
    /// Centroid of the contour, mm.
    pub centre: [f64; 3],
    /// Unit normal of the best-fit plane.
    pub normal: [f64; 3],
    /// First in-plane axis.
    pub axis_u: [f64; 3],
    /// Second in-plane axis (`normal x axis_u`).
    pub axis_v: [f64; 3],
    /// The parametrization used.
    pub parametrization: Parametrization,
    /// Highest harmonic.
    pub order: usize,
    /// Fourier coefficients per fitted coordinate: `[a0, a1, b1, ..., aK, bK]`.
    coefficients: Vec<Vec<f64>>,
    /// RMS distance of the input points to their fitted positions, mm.
    pub rms_mm: f64,
    /// Largest such distance, mm.
    pub max_mm: f64,
    /// The parameter at [`DENSE_STEPS`] equal steps once round from -pi and the arc length up to
    /// each, made once when the curve is fitted: sampling and the length read it.
    #[serde(skip)]
    arc: (Vec<f64>, Vec<f64>),
}

/// Steps of the parameter over which the arc length is tabulated.
const DENSE_STEPS: usize = 20_000;

/// Why no curve was fitted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CurveError {
    /// Fewer than 12 points.
    TooFewPoints {
        /// Given.
        count: usize,
    },
    /// A coordinate is NaN or infinite.
    NonFinite,
    /// No order of the curve fits the points (their basis is degenerate at every order).
    NoFit {
        /// The contour's points.
        count: usize,
        /// The contour's (closed polyline's) length, mm.
        contour_mm: f64,
    },
    /// The fitted curve swings far off the contour between its points (much longer than it).
    Unstable {
        /// The curve's length, mm.
        curve_mm: f64,
        /// The contour's (closed polyline's) length, mm.
        contour_mm: f64,
    },
}

impl std::fmt::Display for CurveError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            CurveError::TooFewPoints { count } => {
                write!(
                    f,
                    "a closed curve needs at least 12 contour points, {count} given"
                )
            }
            CurveError::NonFinite => f.write_str("a contour point is NaN or infinite"),
            CurveError::NoFit { count, contour_mm } => write!(
                f,
                "no closed curve fits the defect contour's {count} points ({contour_mm:.0} mm \
                 around, see contour.ply): it is not a defect's rim. Check that --scan is the \
                 scan of the open defect on this skull (not the implant model or another scan)"
            ),
            CurveError::Unstable {
                curve_mm,
                contour_mm,
            } => write!(
                f,
                "the fitted curve does not follow the contour ({curve_mm:.0} mm long against the contour's {contour_mm:.0} mm): the contour is irregular or has a long gap (see contour.ply)"
            ),
        }
    }
}

impl std::error::Error for CurveError {}

/// Highest order tried: a real defect's rim (300 to 400 mm, corners of a millimetre or two)
/// needs harmonics down to about a millimetre's wavelength; below this, `N / 6` for `N` contour
/// points bounds it.
const MAX_ORDER: usize = 300;
/// Iterations an order's SVD may take before that order is skipped.
const SVD_MAX_ITERATIONS: usize = 10_000;

/// Longest a fitted curve may be against its contour: the fit smooths the contour's scatter, so
/// it is shorter unless it swings off between the points.
const MAX_LENGTH_RATIO: f64 = 1.5;

/// `[1, cos t, sin t, ..., cos Kt, sin Kt]`.
fn basis(t: f64, order: usize) -> Vec<f64> {
    let mut row = Vec::with_capacity(2 * order + 1);
    row.push(1.0);
    for (c, s) in harmonics(t, order) {
        row.push(c);
        row.push(s);
    }
    row
}

/// `(cos kt, sin kt)` for `k = 1..=order`, by the angle-addition recurrence from one `sin_cos`
/// (the error grows by about one rounding per step: under 1e-12 at twice [`MAX_ORDER`], the
/// highest the Gram matrix needs).
fn harmonics(t: f64, order: usize) -> impl Iterator<Item = (f64, f64)> {
    let (s1, c1) = t.sin_cos();
    std::iter::successors(Some((c1, s1)), move |&(c, s)| {
        Some((c * c1 - s * s1, s * c1 + c * s1))
    })
    .take(order)
}

/// Derivative of the basis with respect to `t`.
fn basis_derivative(t: f64, order: usize) -> Vec<f64> {
    let mut row = Vec::with_capacity(2 * order + 1);
    row.push(0.0);
    for (k, (c, s)) in harmonics(t, order).enumerate() {
        let kf = (k + 1) as f64;
        row.push(-kf * s);
        row.push(kf * c);
    }
    row
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// The least-squares normal equations of the Fourier basis up to one order: the Gram matrix
/// `AᵀA`, the moments `Aᵀb` and the norms `bᵀb`, one per column of values.
struct NormalEquations {
    gram: DMatrix<f64>,
    moments: Vec<DVector<f64>>,
    norms: Vec<f64>,
}

impl NormalEquations {
    /// The equations of `values` (columns) at parameters `ts` up to harmonic `max_order`. The
    /// Gram matrix of a Fourier basis holds only the sums `C_m = Σ cos(m t)` and
    /// `S_m = Σ sin(m t)` for `m <= 2 max_order` (products of harmonics are harmonics of the sum
    /// and the difference), so it is built from those in `O(N K)`, not `O(N K²)`.
    fn new(ts: &[f64], values: &[Vec<f64>], max_order: usize) -> Self {
        let width = 2 * max_order + 1;
        // C_m and S_m for m = 0..=2 max_order: as many as the basis has columns.
        let (mut c, mut s) = (vec![0.0; width], vec![0.0; width]);
        c[0] = ts.len() as f64;
        for &t in ts {
            for (m, (cos, sin)) in harmonics(t, 2 * max_order).enumerate() {
                c[m + 1] += cos;
                s[m + 1] += sin;
            }
        }
        // Column 0 is the constant, column 2j - 1 is cos(j t), column 2j is sin(j t).
        let (cos_cos, sin_sin, cos_sin) = (
            |j: usize, k: usize| 0.5 * (c[j.abs_diff(k)] + c[j + k]),
            |j: usize, k: usize| 0.5 * (c[j.abs_diff(k)] - c[j + k]),
            |j: usize, k: usize| {
                let difference = if j >= k { s[j - k] } else { -s[k - j] };
                0.5 * (s[j + k] - difference)
            },
        );
        let gram = DMatrix::from_fn(width, width, |row, column| {
            let (j, j_sin) = (row.div_ceil(2), row > 0 && row % 2 == 0);
            let (k, k_sin) = (column.div_ceil(2), column > 0 && column % 2 == 0);
            match (j_sin, k_sin) {
                (false, false) => cos_cos(j, k),
                (true, true) => sin_sin(j, k),
                (false, true) => cos_sin(j, k),
                (true, false) => cos_sin(k, j),
            }
        });
        let moments = values
            .iter()
            .map(|b| {
                let mut m = DVector::zeros(width);
                for (&t, &v) in ts.iter().zip(b) {
                    m[0] += v;
                    for (j, (cos, sin)) in harmonics(t, max_order).enumerate() {
                        m[2 * j + 1] += v * cos;
                        m[2 * j + 2] += v * sin;
                    }
                }
                m
            })
            .collect();
        NormalEquations {
            gram,
            moments,
            norms: values
                .iter()
                .map(|b| b.iter().map(|v| v * v).sum())
                .collect(),
        }
    }

    /// Order `k`'s coefficients and residual from its own leading block: Cholesky where the
    /// block is well conditioned, the pseudo-inverse by SVD where it is not.
    fn fit_order(&self, k: usize) -> Option<(Vec<Vec<f64>>, f64)> {
        let p = 2 * k + 1;
        let block = self.gram.view((0, 0), (p, p)).into_owned();
        let cholesky = block.clone().cholesky();
        // Bounded: nalgebra's unbounded SVD iterates for minutes on a degenerate block (the CT
        // given as the scan); a block that does not converge skips its order.
        let svd = cholesky
            .is_none()
            .then(|| block.try_svd(true, true, f64::EPSILON, SVD_MAX_ITERATIONS))
            .flatten();
        let mut rss = 0.0;
        let mut coefficients = Vec::with_capacity(self.moments.len());
        for (m, bb) in self.moments.iter().zip(&self.norms) {
            let m = m.rows(0, p).into_owned();
            let x = match (&cholesky, &svd) {
                (Some(c), _) => c.solve(&m),
                (None, Some(svd)) => svd.solve(&m, 1e-12).ok()?,
                (None, None) => return None,
            };
            rss += (bb - x.dot(&m)).max(0.0);
            coefficients.push(x.as_slice().to_vec());
        }
        Some((coefficients, rss))
    }

    /// The order of least GCV over `1..=max_order` for `n` points, each order solved on its own.
    fn fit_each_order(&self, n: usize, max_order: usize) -> Option<(usize, Vec<Vec<f64>>)> {
        (1..=max_order)
            .filter_map(|k| {
                let (coefficients, rss) = self.fit_order(k)?;
                Some((k, coefficients, gcv(n, k, rss)?))
            })
            .min_by(|a, b| a.2.total_cmp(&b.2))
            .map(|(k, c, _)| (k, c))
    }
}

/// Generalized cross-validation of order `k` over `n` points with residual `rss`; none where
/// the order has as many coefficients as points.
fn gcv(n: usize, k: usize, rss: f64) -> Option<f64> {
    let dof = n as f64 - (2 * k + 1) as f64;
    (dof > 0.0).then(|| n as f64 * rss / (dof * dof))
}

/// Picks the order by GCV and returns it with its coefficients (one series per column of
/// `values`). The basis is nested (order `k` is the first `2k + 1` columns of order `K`), so the
/// normal equations are formed once at the largest order, and an order's residual is
/// `bᵀb - xᵀAᵀb` at the least-squares optimum. The Cholesky factor of a leading block is the
/// leading block of the whole one's, and so is the forward solve `L y = Aᵀb`: one factorization
/// gives every order's residual, `bᵀb - |y|²` over the order's `2k + 1` entries. Where uneven
/// sampling leaves the whole Gram matrix ill-conditioned, each order solves its own block.
fn fit_by_gcv(ts: &[f64], values: &[Vec<f64>]) -> Option<(usize, Vec<Vec<f64>>)> {
    let n = ts.len();
    let max_order = (n / 6).clamp(1, MAX_ORDER);
    let equations = NormalEquations::new(ts, values, max_order);
    let Some(whole) = equations.gram.clone().cholesky() else {
        return equations.fit_each_order(n, max_order);
    };
    let l = whole.l();
    let forward: Vec<DVector<f64>> = equations
        .moments
        .iter()
        .map(|m| l.solve_lower_triangular(m))
        .collect::<Option<_>>()?;
    let (k, _) = (1..=max_order)
        .filter_map(|k| {
            let p = 2 * k + 1;
            let rss: f64 = forward
                .iter()
                .zip(&equations.norms)
                .map(|(y, bb)| (bb - y.rows(0, p).norm_squared()).max(0.0))
                .sum();
            Some((k, gcv(n, k, rss)?))
        })
        .min_by(|a, b| a.1.total_cmp(&b.1))?;
    let p = 2 * k + 1;
    let block = l.view((0, 0), (p, p));
    let coefficients = forward
        .iter()
        .map(|y| {
            block
                .tr_solve_lower_triangular(&y.rows(0, p))
                .map(|x| x.as_slice().to_vec())
        })
        .collect::<Option<_>>()?;
    Some((k, coefficients))
}

impl ClosedCurve {
    /// Fits a closed curve through contour points given in order around the contour.
    pub fn fit(points: &[Point3<f64>]) -> Result<ClosedCurve, CurveError> {
        if points.len() < 12 {
            return Err(CurveError::TooFewPoints {
                count: points.len(),
            });
        }
        if !points
            .iter()
            .all(|p| p.coords.iter().all(|c| c.is_finite()))
        {
            return Err(CurveError::NonFinite);
        }
        let n = points.len() as f64;
        let centre = points.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
        let cov = points
            .iter()
            .map(|p| (p.coords - centre) * (p.coords - centre).transpose())
            .sum::<nalgebra::Matrix3<f64>>();
        let eig = cov.symmetric_eigen();
        let mut order: Vec<usize> = (0..3).collect();
        order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
        let axis_u: Vector3<f64> = eig.eigenvectors.column(order[0]).into_owned();
        let mut normal: Vector3<f64> = eig.eigenvectors.column(order[2]).into_owned();
        let mut axis_v = normal.cross(&axis_u);
        // Orient the normal so that the points run counter-clockwise seen from its tip.
        let local: Vec<[f64; 3]> = points
            .iter()
            .map(|p| {
                let d = p.coords - centre;
                [d.dot(&axis_u), d.dot(&axis_v), d.dot(&normal)]
            })
            .collect();
        let signed_area: f64 = (0..local.len())
            .map(|i| {
                let (a, b) = (local[i], local[(i + 1) % local.len()]);
                a[0] * b[1] - a[1] * b[0]
            })
            .sum();
        let local: Vec<[f64; 3]> = if signed_area < 0.0 {
            normal = -normal;
            axis_v = -axis_v;
            local.iter().map(|l| [l[0], -l[1], -l[2]]).collect()
        } else {
            local
        };
        let theta: Vec<f64> = local.iter().map(|l| l[1].atan2(l[0])).collect();
        // Star-shaped: theta increases along the contour, wrapping once.
        let steps: Vec<f64> = (0..theta.len())
            .map(|i| {
                let d = theta[(i + 1) % theta.len()] - theta[i];
                (d + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
            })
            .collect();
        let star_shaped = steps.iter().all(|&d| d > 0.0)
            && (steps.iter().sum::<f64>() - std::f64::consts::TAU).abs() < 1e-6;
        let (parametrization, ts, values) = if star_shaped {
            let r = local
                .iter()
                .map(|l| (l[0] * l[0] + l[1] * l[1]).sqrt())
                .collect();
            let h = local.iter().map(|l| l[2]).collect();
            (Parametrization::PolarAngle, theta, vec![r, h])
        } else {
            let mut s = vec![0.0];
            for i in 1..points.len() {
                s.push(s[i - 1] + (points[i] - points[i - 1]).norm());
            }
            let total = s[s.len() - 1] + (points[0] - points[points.len() - 1]).norm();
            let ts = s
                .iter()
                .map(|v| std::f64::consts::TAU * v / total)
                .collect();
            let cols = (0..3)
                .map(|k| local.iter().map(|l| l[k]).collect())
                .collect();
            (Parametrization::ArcLength, ts, cols)
        };
        let contour_mm: f64 = (0..points.len())
            .map(|i| (points[(i + 1) % points.len()] - points[i]).norm())
            .sum();
        let (k, coefficients) = fit_by_gcv(&ts, &values).ok_or(CurveError::NoFit {
            count: points.len(),
            contour_mm,
        })?;
        let mut curve = ClosedCurve {
            centre: centre.into(),
            normal: normal.into(),
            axis_u: axis_u.into(),
            axis_v: axis_v.into(),
            parametrization,
            order: k,
            coefficients,
            rms_mm: 0.0,
            max_mm: 0.0,
            arc: (Vec::new(), Vec::new()),
        };
        curve.arc = curve.tabulated_arc_length();
        let errors: Vec<f64> = ts
            .iter()
            .zip(points)
            .map(|(&t, p)| (curve.point(t) - p).norm())
            .collect();
        curve.rms_mm = (errors.iter().map(|e| e * e).sum::<f64>() / n).sqrt();
        curve.max_mm = errors.iter().copied().fold(0.0, f64::max);
        let curve_mm = curve.length_mm();
        if curve_mm.is_nan() || curve_mm > MAX_LENGTH_RATIO * contour_mm {
            return Err(CurveError::Unstable {
                curve_mm,
                contour_mm,
            });
        }
        Ok(curve)
    }

    fn frame(&self) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>, Vector3<f64>) {
        (
            self.centre.into(),
            self.axis_u.into(),
            self.axis_v.into(),
            self.normal.into(),
        )
    }

    /// The point at parameter `t` (radians; period 2π).
    pub fn point(&self, t: f64) -> Point3<f64> {
        let (c, u, v, n) = self.frame();
        let series = self.series(t);
        let local = match self.parametrization {
            Parametrization::PolarAngle => {
                let [r, h, _] = series;
                [r * t.cos(), r * t.sin(), h]
            }
            Parametrization::ArcLength => series,
        };
        Point3::from(c + local[0] * u + local[1] * v + local[2] * n)
    }

    /// Each fitted series' value at `t` (zero past the last series), summed harmonic by
    /// harmonic: a curve is sampled tens of thousands of times, so no basis row is formed.
    fn series(&self, t: f64) -> [f64; 3] {
        let mut sums = [0.0; 3];
        for (sum, a) in sums.iter_mut().zip(&self.coefficients) {
            *sum = a[0];
        }
        for (j, (c, s)) in harmonics(t, self.order).enumerate() {
            for (sum, a) in sums.iter_mut().zip(&self.coefficients) {
                *sum += a[2 * j + 1] * c + a[2 * j + 2] * s;
            }
        }
        sums
    }

    /// The derivative of the point with respect to `t`.
    pub fn derivative(&self, t: f64) -> Vector3<f64> {
        let (_, u, v, n) = self.frame();
        let (b, db) = (basis(t, self.order), basis_derivative(t, self.order));
        let local = match self.parametrization {
            Parametrization::PolarAngle => {
                let (r, dr) = (
                    dot(&b, &self.coefficients[0]),
                    dot(&db, &self.coefficients[0]),
                );
                let dh = dot(&db, &self.coefficients[1]);
                let (s, c) = t.sin_cos();
                [dr * c - r * s, dr * s + r * c, dh]
            }
            Parametrization::ArcLength => [0, 1, 2].map(|k| dot(&db, &self.coefficients[k])),
        };
        local[0] * u + local[1] * v + local[2] * n
    }

    /// Points at equal arc length `spacing_mm` apart (the last gap adjusted so the curve closes),
    /// with their parameters, in the curve's counter-clockwise order.
    pub fn sample(&self, spacing_mm: f64) -> Vec<(f64, Point3<f64>)> {
        let (ts, length) = self.dense_arc_length();
        let total = length[length.len() - 1];
        let count = (total / spacing_mm.max(1e-6)).round().max(3.0) as usize;
        let mut out = Vec::with_capacity(count);
        let mut j = 0;
        for i in 0..count {
            let target = total * i as f64 / count as f64;
            while length[j + 1] < target {
                j += 1;
            }
            let f = (target - length[j]) / (length[j + 1] - length[j]).max(1e-300);
            let t = ts[j] + f * (ts[j + 1] - ts[j]);
            out.push((t, self.point(t)));
        }
        out
    }

    /// The curve's length, mm.
    pub fn length_mm(&self) -> f64 {
        let (_, length) = self.dense_arc_length();
        length[length.len() - 1]
    }

    /// The parameter at [`DENSE_STEPS`] equal steps once round from -pi, and the arc length up
    /// to each.
    fn dense_arc_length(&self) -> (&[f64], &[f64]) {
        (&self.arc.0, &self.arc.1)
    }

    /// [`ClosedCurve::dense_arc_length`]'s table, from the series (its points in parallel).
    fn tabulated_arc_length(&self) -> (Vec<f64>, Vec<f64>) {
        let ts: Vec<f64> = (0..=DENSE_STEPS)
            .map(|i| -std::f64::consts::PI + std::f64::consts::TAU * i as f64 / DENSE_STEPS as f64)
            .collect();
        let points: Vec<Point3<f64>> = ts.par_iter().map(|&t| self.point(t)).collect();
        let mut length = Vec::with_capacity(ts.len());
        length.push(0.0);
        for pair in points.windows(2) {
            length.push(length[length.len() - 1] + (pair[1] - pair[0]).norm());
        }
        (ts, length)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::{PI, TAU};

    #[test]
    fn the_harmonics_recurrence_matches_sin_and_cos_to_the_highest_order() {
        for step in 0..200 {
            let t = -PI + TAU * step as f64 / 200.0 + 0.01;
            for (k, (c, s)) in harmonics(t, 2 * MAX_ORDER).enumerate() {
                let (s0, c0) = ((k + 1) as f64 * t).sin_cos();
                assert!(
                    (c - c0).abs() < 1e-12 && (s - s0).abs() < 1e-12,
                    "k {k}, t {t}"
                );
            }
        }
    }

    /// A tilted, lobed outline with a bump in height, `n` points, deterministic noise.
    fn lobed(n: usize, noise: f64) -> Vec<Point3<f64>> {
        let tilt = nalgebra::Rotation3::from_euler_angles(0.3, -0.2, 0.7);
        (0..n)
            .map(|i| {
                let t = -PI + TAU * i as f64 / n as f64;
                let r = 30.0 * (1.0 + 0.12 * (3.0 * t).cos() + 0.05 * (5.0 * t + 0.4).sin());
                let h = 2.0 * (2.0 * t).cos();
                let jitter = noise * ((i as f64 * 12.9898).sin() * 43_758.545).fract();
                Point3::from(
                    tilt * Vector3::new((r + jitter) * t.cos(), (r + jitter) * t.sin(), h)
                        + Vector3::new(100.0, -50.0, 20.0),
                )
            })
            .collect()
    }

    #[test]
    fn star_shaped_outline_is_fitted_in_polar_angle_without_a_kink() {
        let points = lobed(400, 0.05);
        let c = ClosedCurve::fit(&points).unwrap();
        assert_eq!(c.parametrization, Parametrization::PolarAngle);
        assert!(c.order >= 5, "order {} misses the fifth harmonic", c.order);
        assert!(c.rms_mm < 0.05, "rms {}", c.rms_mm);
        // Closed and smooth across theta = +-pi: position and tangent agree on both sides.
        let (a, b) = (c.point(PI - 1e-9), c.point(-PI + 1e-9));
        assert!((a - b).norm() < 1e-6);
        let (da, db) = (c.derivative(PI - 1e-9), c.derivative(-PI + 1e-9));
        assert!((da - db).norm() < 1e-5 * da.norm());
    }

    #[test]
    fn one_factorization_picks_the_order_and_coefficients_each_orders_own_solve_picks() {
        // Unevenly spaced parameters and a noisy outline: the nested factorization must agree
        // with solving every order's block on its own.
        let points = lobed(300, 0.2);
        let ts: Vec<f64> = (0..points.len())
            .map(|i| {
                let u = i as f64 / points.len() as f64;
                TAU * (u + 0.03 * (TAU * u).sin())
            })
            .collect();
        let values: Vec<Vec<f64>> = (0..3)
            .map(|k| points.iter().map(|p| p[k]).collect())
            .collect();
        let (k, coefficients) = fit_by_gcv(&ts, &values).expect("fitted");
        let max_order = ts.len() / 6;
        let (best, own) = NormalEquations::new(&ts, &values, max_order)
            .fit_each_order(ts.len(), max_order)
            .expect("fitted");
        assert!(k > 5, "order {k}");
        assert_eq!(k, best);
        for (x, y) in coefficients.iter().flatten().zip(own.iter().flatten()) {
            assert!((x - y).abs() < 1e-6 * (1.0 + y.abs()), "{x} against {y}");
        }
    }

    #[test]
    fn the_gram_matrix_from_harmonic_sums_is_the_basis_products() {
        let ts: Vec<f64> = (0..97).map(|i| (i as f64 * 0.731).sin() * PI).collect();
        let values = vec![ts.iter().map(|t| t.cos() + 0.3 * t).collect::<Vec<f64>>()];
        let order = 12;
        let equations = NormalEquations::new(&ts, &values, order);
        let a = DMatrix::from_row_iterator(
            ts.len(),
            2 * order + 1,
            ts.iter().flat_map(|&t| basis(t, order)),
        );
        let gram = a.transpose() * &a;
        assert!(
            (&equations.gram - &gram).amax() < 1e-10,
            "{}",
            (&equations.gram - &gram).amax()
        );
        let moments = a.transpose() * DVector::from_column_slice(&values[0]);
        assert!((&equations.moments[0] - moments).amax() < 1e-10);
    }

    #[test]
    fn equal_arc_length_samples() {
        let c = ClosedCurve::fit(&lobed(400, 0.0)).unwrap();
        let samples = c.sample(0.5);
        let gaps: Vec<f64> = (0..samples.len())
            .map(|i| (samples[(i + 1) % samples.len()].1 - samples[i].1).norm())
            .collect();
        let (lo, hi) = gaps
            .iter()
            .fold((f64::INFINITY, 0.0f64), |(l, h), &g| (l.min(g), h.max(g)));
        assert!(lo > 0.49 && hi < 0.51, "gaps {lo}..{hi}");
        assert!((gaps.iter().sum::<f64>() - c.length_mm()).abs() < 0.01);
    }

    #[test]
    fn a_bean_shaped_outline_falls_back_to_arc_length() {
        // A kidney: an ellipse whose top is pushed down past the centre by a smooth dent, so rays
        // from the centroid cross the outline twice.
        let n = 600;
        let points: Vec<Point3<f64>> = (0..n)
            .map(|i| {
                let t = TAU * i as f64 / n as f64;
                let dent = 28.0 * (-((t - PI / 2.0) / 0.7).powi(2)).exp();
                Point3::new(30.0 * t.cos(), 20.0 * t.sin() - dent, 0.5 * t.sin())
            })
            .collect();
        let c = ClosedCurve::fit(&points).unwrap();
        assert_eq!(c.parametrization, Parametrization::ArcLength);
        assert!(c.max_mm < 0.2, "max {}", c.max_mm);
    }

    #[test]
    fn too_few_or_bad_points_are_refused() {
        assert_eq!(
            ClosedCurve::fit(&lobed(8, 0.0)).unwrap_err(),
            CurveError::TooFewPoints { count: 8 }
        );
        let mut p = lobed(50, 0.0);
        p[3].x = f64::NAN;
        assert_eq!(ClosedCurve::fit(&p).unwrap_err(), CurveError::NonFinite);
    }
}
