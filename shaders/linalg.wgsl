// src/model/linalg.rs: Gaussian elimination with partial pivoting on `jac`, right side `rhs`.
var<private> rhs: array<f32, 6>;

fn solve6() -> bool {
    var amax = 0.0;
    for (var i = 0u; i < LEGS; i++) {
        for (var j = 0u; j < POSE_COORDS; j++) {
            amax = max(amax, abs(jac[i][j]));
        }
    }
    let tiny = amax * F32_EPSILON * PIVOT_EPSILONS;
    for (var col = 0u; col < 6u; col++) {
        var piv = col;
        for (var r = col + 1u; r < 6u; r++) {
            if (abs(jac[r][col]) > abs(jac[piv][col])) {
                piv = r;
            }
        }
        let pivot = abs(jac[piv][col]);
        if (!(pivot > tiny)) {
            return false;
        }
        let row = jac[col];
        jac[col] = jac[piv];
        jac[piv] = row;
        let b = rhs[col];
        rhs[col] = rhs[piv];
        rhs[piv] = b;
        for (var r = col + 1u; r < 6u; r++) {
            let f = jac[r][col] / jac[col][col];
            for (var c = col; c < 6u; c++) {
                jac[r][c] = jac[r][c] - f * jac[col][c];
            }
            rhs[r] = rhs[r] - f * rhs[col];
        }
    }
    for (var rr = 0; rr < 6; rr++) {
        let r = u32(5 - rr);
        var s = rhs[r];
        for (var c = r + 1u; c < 6u; c++) {
            s = s - jac[r][c] * rhs[c];
        }
        rhs[r] = s / jac[r][r];
    }
    return true;
}
