//! Scratch: the paper's qualitative targets for a study with overrides.
use hexrobust::kernel::{self, Record};
use hexrobust::model::controller::Law;
use hexrobust::study::Study;
use std::path::Path;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let study = Study::load_with(Path::new(&args[0]), &args[1..]).unwrap();
    let sp = study.setpoints().unwrap();
    for law in [Law::Pi, Law::Smc] {
        let sc = study.law_scenario(law);
        let (m, tr) = kernel::simulate::<f64>(&sc, &sp, Record::Every);
        let n = tr.steps.len();
        let (mut first, mut nf, mut hold, mut nh) = (0.0, 0, 0.0, 0);
        let (mut ext_lag, mut ret_lag) = (0.0f64, 0.0f64);
        let (mut up, mut lo) = (f64::MIN, f64::MAX);
        let mut maxabs_move = 0.0f64;
        for (k, st) in tr.steps.iter().enumerate() {
            let moving = (0..6).any(|i| sp.v_d[k][i].abs() > 1e-9);
            if st.t_s < 0.5 {
                first += st.abs_error_sum_mm;
                nf += 1;
            }
            if !moving {
                hold += st.abs_error_sum_mm;
                nh += 1;
            }
            for i in 0..6 {
                let e = st.e_mm[i]; // x - x_d
                up = up.max(-e);
                lo = lo.min(-e);
                if sp.v_d[k][i] > 1e-6 {
                    ext_lag = ext_lag.max(-e);
                }
                if sp.v_d[k][i] < -1e-6 {
                    ret_lag = ret_lag.max(e);
                }
                if moving {
                    maxabs_move = maxabs_move.max(e.abs());
                }
            }
        }
        let _ = n;
        if std::env::var("JSON").is_ok() {
            println!("{{\"law\":\"{:?}\",\"mean\":{},\"power\":{},\"first\":{},\"holds\":{},\"upper\":{},\"lower\":{},\"peak_move\":{},\"dd\":{}}}",
                law, m.mean_abs_error_sum_mm, m.mean_power_w, first / nf as f64, hold / nh as f64, up, lo, maxabs_move, m.chattering.mean_abs_duty_change_per_step);
            continue;
        }
        println!("{:?}: mean {:.3} mm, power {:.3} W, first0.5 {:.3}, holds {:.3}, paper-sign upper {:+.3} lower {:+.3}, ext lag {:.3} ret lag {:.3}, max|e| moving {:.3}, rev {}",
            law, m.mean_abs_error_sum_mm, m.mean_power_w, first / nf as f64, hold / nh as f64, up, lo, ext_lag, ret_lag, maxabs_move, m.chattering.mean_abs_duty_change_per_step);
    }
}
