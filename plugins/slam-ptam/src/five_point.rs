//! The five-point relative pose of Nistér (2004) in the Gröbner-basis form of Stewénius,
//! Engels & Nistér (2006): the essential matrix is a combination `xX + yY + zZ + W` of the
//! null space of the epipolar constraints, the ten cubic constraints on it are reduced by
//! Gauss–Jordan elimination, and the solutions are the eigenvectors of the action matrix
//! of multiplication by `x`. Unlike the eight-point method it stays valid for planar scenes.
use remar_core::nalgebra::{linalg::Schur, Complex, DMatrix, DVector, Matrix3, SMatrix, Vector2};

/// Monomials of degree ≤ 3 in x, y, z: the ten cubics first (eliminated), then the basis.
const MONOMIALS: [(u8, u8, u8); 20] = [
    (3, 0, 0),
    (2, 1, 0),
    (2, 0, 1),
    (1, 2, 0),
    (1, 1, 1),
    (1, 0, 2),
    (0, 3, 0),
    (0, 2, 1),
    (0, 1, 2),
    (0, 0, 3),
    (2, 0, 0),
    (1, 1, 0),
    (1, 0, 1),
    (0, 2, 0),
    (0, 1, 1),
    (0, 0, 2),
    (1, 0, 0),
    (0, 1, 0),
    (0, 0, 1),
    (0, 0, 0),
];

fn monomial_index(e: (u8, u8, u8)) -> Option<usize> {
    MONOMIALS.iter().position(|&m| m == e)
}

type Poly = [f64; 20];

fn mul(a: &Poly, b: &Poly) -> Poly {
    let mut out = [0.0; 20];
    for (i, &ca) in a.iter().enumerate() {
        if ca == 0.0 {
            continue;
        }
        for (j, &cb) in b.iter().enumerate() {
            if cb == 0.0 {
                continue;
            }
            let (p, q) = (MONOMIALS[i], MONOMIALS[j]);
            if let Some(k) = monomial_index((p.0 + q.0, p.1 + q.1, p.2 + q.2)) {
                out[k] += ca * cb;
            }
        }
    }
    out
}

fn add(a: &Poly, b: &Poly) -> Poly {
    std::array::from_fn(|k| a[k] + b[k])
}

fn scale(a: &Poly, s: f64) -> Poly {
    std::array::from_fn(|k| a[k] * s)
}

/// Essential matrices `E` with `q2ᵀ E q1 = 0` for five correspondences in normalised
/// coordinates (x/z, y/z) of camera 1 and camera 2; up to ten, each of unit norm.
pub fn essential_matrices(q1: &[Vector2<f64>; 5], q2: &[Vector2<f64>; 5]) -> Vec<Matrix3<f64>> {
    // Rows of the epipolar constraint on E in row-major order, padded to 9×9 for a full SVD.
    let mut constraints = SMatrix::<f64, 9, 9>::zeros();
    for k in 0..5 {
        let a = [q1[k].x, q1[k].y, 1.0];
        let b = [q2[k].x, q2[k].y, 1.0];
        for r in 0..3 {
            for c in 0..3 {
                constraints[(k, 3 * r + c)] = b[r] * a[c];
            }
        }
    }
    let Some(svd) = remar_core::geometry::bounded_svd(constraints, false, true) else {
        return Vec::new();
    };
    let Some(v_t) = svd.v_t else {
        return Vec::new();
    };
    // The four right singular vectors of the smallest singular values span the null space.
    let mut order: Vec<usize> = (0..9).collect();
    order.sort_by(|&a, &b| svd.singular_values[a].total_cmp(&svd.singular_values[b]));
    let basis: Vec<[f64; 9]> = order[..4]
        .iter()
        .map(|&i| std::array::from_fn(|k| v_t[(i, k)]))
        .collect();
    // E's entries as polynomials: x·X + y·Y + z·Z + W.
    let entry = |r: usize, c: usize| -> Poly {
        let mut p = [0.0; 20];
        p[16] = basis[0][3 * r + c];
        p[17] = basis[1][3 * r + c];
        p[18] = basis[2][3 * r + c];
        p[19] = basis[3][3 * r + c];
        p
    };
    let e: [[Poly; 3]; 3] = std::array::from_fn(|r| std::array::from_fn(|c| entry(r, c)));
    let minor = |r1: usize, c1: usize, r2: usize, c2: usize| {
        add(
            &mul(&e[r1][c1], &e[r2][c2]),
            &scale(&mul(&e[r1][c2], &e[r2][c1]), -1.0),
        )
    };
    let determinant = add(
        &add(
            &mul(&e[0][0], &minor(1, 1, 2, 2)),
            &scale(&mul(&e[0][1], &minor(1, 0, 2, 2)), -1.0),
        ),
        &mul(&e[0][2], &minor(1, 0, 2, 1)),
    );
    let e_et: [[Poly; 3]; 3] = std::array::from_fn(|i| {
        std::array::from_fn(|j| {
            (0..3).fold([0.0; 20], |sum, k| add(&sum, &mul(&e[i][k], &e[j][k])))
        })
    });
    let trace = add(&add(&e_et[0][0], &e_et[1][1]), &e_et[2][2]);
    let mut system = DMatrix::<f64>::zeros(10, 20);
    for (k, c) in determinant.iter().enumerate() {
        system[(0, k)] = *c;
    }
    for i in 0..3 {
        for j in 0..3 {
            let product = (0..3).fold([0.0; 20], |sum, k| add(&sum, &mul(&e_et[i][k], &e[k][j])));
            let row = add(&scale(&product, 2.0), &scale(&mul(&trace, &e[i][j]), -1.0));
            for (k, c) in row.iter().enumerate() {
                system[(1 + 3 * i + j, k)] = *c;
            }
        }
    }
    if !gauss_jordan(&mut system) {
        return Vec::new();
    }
    // Multiplication by x on the basis [x², xy, xz, y², yz, z², x, y, z, 1]: the products
    // x³ … xz² are cubics 0–5, reduced by the eliminated system; x·x, x·y, x·z, x·1 are basis.
    let mut action = DMatrix::<f64>::zeros(10, 10);
    for (row, cubic) in (0..6).enumerate() {
        for j in 0..10 {
            action[(row, j)] = -system[(cubic, 10 + j)];
        }
    }
    action[(6, 0)] = 1.0;
    action[(7, 1)] = 1.0;
    action[(8, 2)] = 1.0;
    action[(9, 6)] = 1.0;
    let mut solutions = Vec::new();
    let Some(eigenvalues) = eigenvalues(&action) else {
        return solutions;
    };
    for lambda in eigenvalues.iter() {
        if lambda.im.abs() > 1e-8 * lambda.re.abs().max(1.0) {
            continue;
        }
        let shifted = &action - DMatrix::<f64>::identity(10, 10) * lambda.re;
        let Some(svd) = remar_core::geometry::bounded_svd(shifted, false, true) else {
            continue;
        };
        let Some(v_t) = svd.v_t else { continue };
        let smallest = (0..10)
            .min_by(|&a, &b| svd.singular_values[a].total_cmp(&svd.singular_values[b]))
            .unwrap_or(9);
        let v = v_t.row(smallest);
        if v[9].abs() < 1e-12 {
            continue;
        }
        let (x, y, z) = (v[6] / v[9], v[7] / v[9], v[8] / v[9]);
        let mut essential = Matrix3::zeros();
        for r in 0..3 {
            for c in 0..3 {
                let k = 3 * r + c;
                essential[(r, c)] =
                    x * basis[0][k] + y * basis[1][k] + z * basis[2][k] + basis[3][k];
            }
        }
        let norm = essential.norm();
        if norm > 0.0 && norm.is_finite() {
            solutions.push(essential / norm);
        }
    }
    solutions
}

/// The action matrix's eigenvalues, or `None` where the QR iteration does not settle.
///
/// nalgebra's `complex_eigenvalues` iterates without a bound, and some action matrices of
/// real fr1_rpy samples keep it cycling for ever at machine precision; the transpose has the
/// same eigenvalues and a different iteration path. A sample neither settles for is skipped,
/// as RANSAC skips any degenerate sample.
fn eigenvalues(action: &DMatrix<f64>) -> Option<DVector<Complex<f64>>> {
    const MAX_ITERATIONS: usize = 10_000;
    let settle = |m: DMatrix<f64>| Schur::try_new(m, f64::EPSILON, MAX_ITERATIONS);
    settle(action.clone())
        .or_else(|| settle(action.transpose()))
        .map(|schur| schur.complex_eigenvalues())
}

/// Reduces the first 10 columns of a 10×20 system to the identity; false when singular.
fn gauss_jordan(m: &mut DMatrix<f64>) -> bool {
    let rows = m.nrows();
    for col in 0..rows {
        let Some(pivot) =
            (col..rows).max_by(|&a, &b| m[(a, col)].abs().total_cmp(&m[(b, col)].abs()))
        else {
            return false;
        };
        if m[(pivot, col)].abs() < 1e-12 {
            return false;
        }
        m.swap_rows(col, pivot);
        let p = m[(col, col)];
        for k in 0..m.ncols() {
            m[(col, k)] /= p;
        }
        for r in 0..rows {
            if r != col {
                let f = m[(r, col)];
                if f != 0.0 {
                    for k in 0..m.ncols() {
                        m[(r, k)] -= f * m[(col, k)];
                    }
                }
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use remar_core::nalgebra::{Isometry3, Point3, Vector3};

    fn skew(t: &Vector3<f64>) -> Matrix3<f64> {
        Matrix3::new(0.0, -t.z, t.y, t.z, 0.0, -t.x, -t.y, t.x, 0.0)
    }

    fn check(points: &[Point3<f64>; 5]) {
        let camera2_from_camera1 = Isometry3::new(
            Vector3::new(0.3, -0.05, 0.1),
            Vector3::new(0.02, -0.15, 0.04),
        );
        let q1 = points.map(|p| Vector2::new(p.x / p.z, p.y / p.z));
        let q2 = points.map(|p| {
            let p2 = camera2_from_camera1 * p;
            Vector2::new(p2.x / p2.z, p2.y / p2.z)
        });
        let truth = skew(&camera2_from_camera1.translation.vector)
            * camera2_from_camera1.rotation.to_rotation_matrix().matrix();
        let truth = truth / truth.norm();
        let found = essential_matrices(&q1, &q2);
        assert!(!found.is_empty());
        let best = found
            .iter()
            .map(|e| (e - truth).norm().min((e + truth).norm()))
            .fold(f64::INFINITY, f64::min);
        assert!(
            best < 1e-6,
            "closest of {} solutions is {best} away",
            found.len()
        );
    }

    #[test]
    fn a_sample_whose_eigenvalues_never_settle_returns_instead_of_spinning() {
        // Five trails of a fr1_rpy start (frame 1, rolling shutter rectified) on which
        // nalgebra's unbounded QR iteration cycled for ever.
        let q1 = [
            (-0.37000460460613643, -0.20776265429390914),
            (0.5402473029566656, 0.03488022295795163),
            (-0.39277656344153605, 0.32005759173850845),
            (-0.3091947103619331, 0.28553444009329976),
            (0.5422524117837813, 0.06132009427549658),
        ]
        .map(|(x, y)| Vector2::new(x, y));
        let q2 = [
            (-0.3880643715872216, -0.30032247829152614),
            (0.4903394673192589, -0.10293787509898109),
            (-0.39351775730272237, 0.22318202310578697),
            (-0.3069265787117141, 0.23909015945591067),
            (0.538900141738887, -0.020678299322692387),
        ]
        .map(|(x, y)| Vector2::new(x, y));
        let found = essential_matrices(&q1, &q2);
        // The transpose's iteration settles: the sample keeps its solutions.
        assert!(!found.is_empty());
        for essential in found {
            let mut singular = essential.singular_values().as_slice().to_vec();
            singular.sort_by(f64::total_cmp);
            assert!(
                singular[0] < 1e-6 && (singular[2] - singular[1]).abs() < 1e-6,
                "{singular:?}"
            );
            for (a, b) in q1.iter().zip(&q2) {
                let residual = b.push(1.0).dot(&(essential * a.push(1.0)));
                assert!(residual.abs() < 1e-6, "epipolar residual {residual}");
            }
        }
    }

    #[test]
    fn recovers_the_true_essential_matrix_for_a_general_scene() {
        check(&[
            Point3::new(0.1, 0.2, 3.0),
            Point3::new(-0.5, 0.3, 4.0),
            Point3::new(0.7, -0.4, 2.5),
            Point3::new(-0.2, -0.6, 3.5),
            Point3::new(0.4, 0.5, 5.0),
        ]);
    }

    #[test]
    fn recovers_the_true_essential_matrix_for_a_planar_scene() {
        // All five on the plane z = 3 + 0.2x: the case the eight-point method cannot handle.
        let on_plane = |x: f64, y: f64| Point3::new(x, y, 3.0 + 0.2 * x);
        check(&[
            on_plane(0.1, 0.2),
            on_plane(-0.5, 0.3),
            on_plane(0.7, -0.4),
            on_plane(-0.2, -0.6),
            on_plane(0.4, 0.5),
        ]);
    }
}
