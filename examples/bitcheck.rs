// Temporary: prints every metric of a CPU run bit for bit, to diff before/after.
use hexrobust::controller::{ControllerKind, Controller, Switching};
use hexrobust::engine::{Backend, CpuBackend, Population};
use hexrobust::study::Study;
use std::path::Path;

fn main() {
    let st = Study::load(Path::new("studies/paper.toml")).unwrap();
    let sp = st.setpoints().unwrap().truncated(3000);
    let pop = Population { nominal: st.nominal_instance(), spread: 0.2, seed: st.seed };
    for kind in ControllerKind::ALL {
        for variant in 0..2 {
            let mut run = st.run_spec(kind);
            if variant == 1 {
                if let Controller::Smc(p) = &mut run.controller { p.switching = Switching::Sign; }
                if let Controller::Pi(_) = run.controller { run.sensor_bits = 16; }
            }
            let mut b = CpuBackend::new(&run, &sp, 1);
            let mut inst: Vec<_> = (0..101u64).map(|i| pop.instance(i)).collect();
            for (n, i) in inst.iter_mut().enumerate() { if n % 7 == 3 { i.noise_counts = 0.0; } if n == 5 { for l in &mut i.legs { l.actuator.b = -1e5; } } }
            let m = b.run_batch(&inst).unwrap();
            println!("{}", serde_json::to_string(&m).unwrap());
        }
    }
}
