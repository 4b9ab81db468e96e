//! Debugging aid: prints one flight of the UAV's proportional pilot, step by step
//! (altitude, attitude, airspeed, action, battery), climbing from 40 m toward goals
//! at 110 m in calm weather. It was an ignored test; it asserts nothing.
//!
//! ```text
//! cargo run --release --example uav_pilot_flight
//! ```

use alpaca::app::uav::{PilotAgent, UavApp, UavSimulator, idx};
use alpaca::app::{Agent, Application, Expectations, Simulator};
use alpaca::traj::Scenario;

/// Airspeed (m/s) of a state: velocity relative to the local wind.
fn airspeed(s: &[f32]) -> f32 {
    let ax = s[idx::VX] - s[idx::WIND_X];
    let ay = s[idx::VY] - s[idx::WIND_Y];
    let az = s[idx::VZ] - s[idx::WIND_Z];
    (ax * ax + ay * ay + az * az).sqrt()
}

/// Mid-range parameters, calm and warm, no buildings, a full battery, and the
/// climb of the `more_payload_climbs_slower` test.
fn scenario() -> Scenario {
    let mut params: std::collections::BTreeMap<String, f64> = UavApp::new()
        .default_range()
        .params
        .iter()
        .map(|(k, iv)| (k.clone(), (iv.min + iv.max) / 2.0))
        .collect();
    for (k, v) in [
        ("start_alt", 40.0),
        ("start_yaw", 0.0),
        ("start_speed", 14.0),
        ("wind_speed", 0.0),
        ("wind_vertical", 0.0),
        ("gust_amplitude", 0.0),
        ("temperature", 20.0),
        ("payload", 0.0),
        ("battery_init", 1.0),
        ("n_buildings", 0.0),
        ("turbulence", 0.0),
        ("goal0_distance", 420.0),
        ("goal0_bearing", 0.0),
        ("goal0_alt", 110.0),
        ("goal1_distance", 420.0),
        ("goal1_bearing", -1.3),
        ("goal1_alt", 110.0),
    ] {
        params.insert(k.to_string(), v);
    }
    Scenario {
        app: "uav".into(),
        seed: 3,
        stochastic: false,
        params,
        hidden: vec![],
    }
}

fn main() -> anyhow::Result<()> {
    let s = scenario();
    let mut sim = UavSimulator::new();
    let mut pilot = PilotAgent::new(0.0);
    let mut obs = sim.reset(&s)?;
    pilot.reset(&s, &obs);
    for k in 0..300 {
        let a = pilot.act(&obs, &Expectations::default());
        let r = sim.step(&a);
        let st = &r.obs.state;
        println!(
            "{k:3} z {:6.1} roll {:6.2} pitch {:6.2} yaw {:6.2} va {:5.1} a [{:5.2} {:5.2} {:5.2} {:5.2}] bat {:.3}",
            st[idx::Z],
            st[idx::ROLL],
            st[idx::PITCH],
            st[idx::YAW],
            airspeed(st),
            a[0],
            a[1],
            a[2],
            a[3],
            st[idx::BATTERY]
        );
        if let Some(d) = r.done {
            println!("{d:?}");
            break;
        }
        obs = r.obs;
    }
    Ok(())
}
