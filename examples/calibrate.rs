use hexrobust::{controller::ControllerKind, sim, study::Study};
fn main() {
    let path = std::env::args().nth(1).unwrap_or("studies/paper.toml".into());
    let text = std::fs::read_to_string(&path).unwrap();
    let overrides: Vec<String> = std::env::args().skip(2).collect();
    let mut v: toml::Value = toml::from_str(&text).unwrap();
    for o in &overrides {
        let (k, val) = o.split_once('=').unwrap();
        let parts: Vec<&str> = k.split('.').collect();
        let mut t = &mut v;
        for p in &parts[..parts.len() - 1] { t = t.get_mut(*p).unwrap(); }
        let parsed: toml::Value = toml::from_str(&format!("x = {val}")).unwrap();
        t.as_table_mut().unwrap().insert(parts[parts.len()-1].into(), parsed["x"].clone());
    }
    let st = Study::parse(&toml::to_string(&v).unwrap(), path.as_ref()).unwrap_or_else(|e| panic!("{e}"));
    let sp = st.setpoints().unwrap_or_else(|e| panic!("{e}"));
    for kind in ControllerKind::ALL {
        let (m, _) = sim::simulate::<f64>(&st.scenario(kind), &sp, sim::Record::None);
        println!("{:4} E={:.3} peak={:.3} (+{:.3}/{:.3}) P={:.3} focus={:.3} chat dd={:.4} rev={:.1} sat={:.3} contacts={} zmax={:.3} xmax={:.3} s={:?}",
            kind.label(), m.mean_abs_error_sum_mm, m.peak_leg_error_mm, m.max_leg_error_mm, m.min_leg_error_mm, m.mean_power_w, m.focus_yield,
            m.chattering.mean_abs_duty_change_per_step, m.chattering.duty_sign_reversals_per_s,
            m.legs.iter().map(|l| l.saturated_fraction).fold(0.0, f64::max), m.end_stop_contacts, m.max_pose_error.z_mm, m.max_pose_error.x_mm, m.sliding.map(|s| s.rms_s_mm_s));
    }
}
