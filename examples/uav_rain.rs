//! **UAV relays in moving rain** (`models/uav-rain.json`, docs/math.md §9).
//!
//! Three ground users send to a base through two UAV relays. A hop from `s` to `s'` succeeds
//! with probability `exp(−‖ζ_s − ζ_s'‖²/R²)`, reduced inside a rain cell (an environment
//! block: centre, radius, attenuation) that drifts across the area; a failed hop stays at `s`
//! and is retried, paying its energy again. The transitions therefore depend on the UAV
//! positions and on the rain, and so does the gradient the feedback law steers the UAVs by.
//!
//! The program solves at the initial positions, prints the gradient with respect to the
//! UAVs and to the rain cell, then runs the tracking law while the cell drifts and prints,
//! per frame, the cell's centre, the UAVs and the free energy.
//!
//! Run: `cargo run --release --example uav_rain`.

use parasdm::dynamics::{ControlLaw, SimulationSettings, Simulator};
use parasdm::format::{self, ModelFile};
use parasdm::{ParaSdm, SoftSettings, SoftSolver};

pub fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/models/uav-rain.json");
    let ModelFile::Tabular(file) = format::load(path)? else {
        return Err("uav-rain.json is a tabular file".into());
    };
    let model = file.compile()?;
    let params = model.parameters();
    let rain = params.environment_index("rain").ok_or("no rain block")?;
    let beta = 2.0;

    let mut solver = SoftSolver::new(&model, beta, SoftSettings::default())?;
    let free_energy = solver.solve()?.fixed_point.free_energy;
    let gradient = solver.gradient()?;
    println!("β = {beta}: free energy {free_energy:.4}");
    for uav in ["uav-1", "uav-2"] {
        let s = model.state_index(uav).ok_or("no such UAV")?;
        let o = params.zeta_offset(s);
        println!("  ∂𝒱/∂{uav} = {:?}", &gradient[o..o + 2]);
    }
    let o = params.environment_offset(rain);
    println!(
        "  ∂𝒱/∂rain (centre, radius, attenuation) = {:?}",
        &gradient[o..o + 4]
    );

    let settings = SimulationSettings::default()
        .beta(beta)
        .law(ControlLaw::Tracking {
            gain: 2.0,
            sampling: None,
        })
        .horizon(15.0)
        .output_interval(1.5);
    let sim = Simulator::new(&model).settings(settings).run()?;
    let (u1, u2) = (
        params.zeta_offset(model.state_index("uav-1").ok_or("uav-1")?),
        params.zeta_offset(model.state_index("uav-2").ok_or("uav-2")?),
    );
    println!("\n|    t | rain centre | uav-1 | uav-2 | 𝒱 |");
    println!("|---:|---|---|---|---:|");
    for f in &sim.frames {
        let p = &f.parameters;
        println!(
            "| {:4.1} | ({:5.2}, {:5.2}) | ({:5.2}, {:5.2}) | ({:5.2}, {:5.2}) | {:.4} |",
            f.t,
            p[o],
            p[o + 1],
            p[u1],
            p[u1 + 1],
            p[u2],
            p[u2 + 1],
            f.free_energy
        );
    }
    println!("\nstop: {:?}", sim.stop);
    Ok(())
}
