//! The machine of the flow-wrapper scenario (see [`super`] for the choices): its geometry and
//! jaw cam, the two plants, the virtual master's motion over a run and the axes' references.

use super::super::cam::{CamError, CamTable, CamTableFile, SegmentFile};
use super::super::gear::{Gear, GearError, GearRatio};
use super::super::laws::Law;
use super::super::master::{
    velocity_from_ppm, MasterConfig, MasterError, MasterStatus, Ramp, VirtualMaster,
};
use super::super::{MasterState, SlaveSetpoint};
use crate::axis::{AxisParams, AxisReference};
use crate::axis_scenarios::DT_S;
use crate::trajectory::MotionLimits;
use std::f64::consts::TAU;
use std::fmt;
use std::ops::Range;

/// Master acceleration and deceleration limit (mm of film/s²).
pub const MASTER_ACCEL_MM_PER_S2: f64 = 500.0;
/// Master jerk limit (mm of film/s³).
pub const MASTER_JERK_MM_PER_S3: f64 = 5000.0;
/// Master quick-stop deceleration (mm of film/s²), not used by the runs.
pub const MASTER_QUICK_STOP_MM_PER_S2: f64 = 2500.0;
/// Highest line rate the master accepts (products per minute).
pub const MAX_PPM: f64 = 250.0;
/// Jaw inertia (kg m²), load side.
pub const JAW_INERTIA_KGM2: f64 = 0.015;
/// Film roller inertia (kg m²), load side.
pub const FILM_INERTIA_KGM2: f64 = 0.005;
/// Periods simulated after the master has stopped (the loops settle; nothing is measured).
const STOP_TAIL_PERIODS: usize = 200;
/// The longest run [`FlowWrapper::master_run`] simulates (s): a guard, not a limit of the model.
const MAX_RUN_S: f64 = 600.0;

/// The geometry of the film feed and the jaw (see the module doc for the chosen values).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Geometry {
    /// Film per product (mm), the master's cycle.
    pub pitch_mm: f64,
    /// Radius of the film pull roller (mm).
    pub roller_radius_mm: f64,
    /// Radius of the cross-seal jaw, to its sealing surface (mm).
    pub jaw_radius_mm: f64,
    /// Length of film (mm) over which the jaw's surface moves with the film, centred on the cut.
    pub seal_zone_mm: f64,
    /// Where the cut falls in each product's cycle (mm of film after the product's mark).
    pub cut_offset_mm: f64,
}

impl Geometry {
    /// The machine of the module doc: 250 mm pitch, 40 mm roller, 50 mm jaw, 50 mm seal zone,
    /// the cut at 125 mm.
    pub const STANDARD: Geometry = Geometry {
        pitch_mm: 250.0,
        roller_radius_mm: 40.0,
        jaw_radius_mm: 50.0,
        seal_zone_mm: 50.0,
        cut_offset_mm: 125.0,
    };

    /// Checks that every length is finite and positive, that the seal zone lies inside the
    /// product cycle (not across its wrap) and that the jaw turns less than once in it.
    pub fn validate(&self) -> Result<(), FlowWrapperError> {
        for (name, value) in [
            ("pitch_mm", self.pitch_mm),
            ("roller_radius_mm", self.roller_radius_mm),
            ("jaw_radius_mm", self.jaw_radius_mm),
            ("seal_zone_mm", self.seal_zone_mm),
            ("cut_offset_mm", self.cut_offset_mm),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(FlowWrapperError::InvalidParameter { name, value });
            }
        }
        let (start_mm, end_mm) = self.seal_zone_range_mm();
        if start_mm <= 0.0 || end_mm >= self.pitch_mm {
            return Err(FlowWrapperError::SealZoneOutsideCycle {
                start_mm,
                end_mm,
                pitch_mm: self.pitch_mm,
            });
        }
        let circumference_mm = TAU * self.jaw_radius_mm;
        if self.seal_zone_mm >= circumference_mm {
            return Err(FlowWrapperError::SealZoneLongerThanJaw {
                seal_zone_mm: self.seal_zone_mm,
                circumference_mm,
            });
        }
        Ok(())
    }

    /// The seal zone within a product cycle, `(start, end)` (mm of film after the mark).
    pub fn seal_zone_range_mm(&self) -> (f64, f64) {
        let half = self.seal_zone_mm / 2.0;
        (self.cut_offset_mm - half, self.cut_offset_mm + half)
    }

    /// Whether a master position (mm of film) is in a seal zone.
    pub fn in_seal_zone(&self, master_mm: f64) -> bool {
        let r = master_mm.rem_euclid(self.pitch_mm);
        let (start, end) = self.seal_zone_range_mm();
        (start..=end).contains(&r)
    }

    /// The jaw's rate in the seal zone, `1/r` (rad per mm of film): its surface moves with the
    /// film.
    pub fn seal_slope_rad_per_mm(&self) -> f64 {
        1.0 / self.jaw_radius_mm
    }

    /// The jaw's mean rate outside the seal zone (rad per mm of film): the rest of the turn over
    /// the rest of the pitch. The catch-up quintics meet at this slope at the cam's wrap.
    pub fn catch_up_slope_rad_per_mm(&self) -> f64 {
        (TAU - self.seal_zone_mm / self.jaw_radius_mm) / (self.pitch_mm - self.seal_zone_mm)
    }

    /// The jaw's angle at the cut (rad, in `[0, 2π)`): both catch-up segments at the mean
    /// catch-up slope, then half the seal zone.
    pub fn cut_angle_rad(&self) -> f64 {
        let (start, _) = self.seal_zone_range_mm();
        self.catch_up_slope_rad_per_mm() * start + self.seal_zone_mm / (2.0 * self.jaw_radius_mm)
    }

    /// Where product `product`'s cut belongs on the film (mm): `product * pitch + cut_offset`.
    pub fn ideal_cut_mm(&self, product: i64) -> f64 {
        product as f64 * self.pitch_mm + self.cut_offset_mm
    }

    /// The jaw's cam as a file (slave in rad, master in mm of film): catch-up quintic, the seal
    /// zone's straight line, catch-up quintic.
    pub fn jaw_cam_file(&self) -> CamTableFile {
        let (a_mm, b_mm) = self.seal_zone_range_mm();
        let seal = self.seal_slope_rad_per_mm();
        let catch_up = self.catch_up_slope_rad_per_mm();
        let half_rad = self.seal_zone_mm / (2.0 * self.jaw_radius_mm);
        let cut = self.cut_angle_rad();
        let (a_rad, b_rad) = (cut - half_rad, cut + half_rad);
        CamTableFile {
            master_period: self.pitch_mm,
            periodic: true,
            segments: vec![
                SegmentFile::new(0.0, a_mm, 0.0, a_rad, Law::Poly5).with_slopes(catch_up, seal),
                SegmentFile::new(a_mm, b_mm, a_rad, b_rad, Law::StraightLine),
                SegmentFile::new(b_mm, self.pitch_mm, b_rad, TAU, Law::Poly5)
                    .with_slopes(seal, catch_up),
            ],
        }
    }
}

/// The default packaging-axis preset (design note section 1) with another load-side inertia
/// `inertia_kgm2`: the same viscous coefficient, torque limit, encoder and friction.
pub fn packaging_axis_with_inertia(inertia_kgm2: f64) -> AxisParams {
    let preset = AxisParams::packaging_axis();
    let b_nms_per_rad = preset.m0 / preset.n0;
    AxisParams {
        k0: 1.0 / inertia_kgm2,
        m0: b_nms_per_rad / inertia_kgm2,
        n0: 1.0 / inertia_kgm2,
        ..preset
    }
}

/// The jaw's plant: the packaging preset at [`JAW_INERTIA_KGM2`].
pub fn jaw_plant() -> AxisParams {
    packaging_axis_with_inertia(JAW_INERTIA_KGM2)
}

/// The film roller's plant: the packaging preset at [`FILM_INERTIA_KGM2`].
pub fn film_plant() -> AxisParams {
    packaging_axis_with_inertia(FILM_INERTIA_KGM2)
}

/// Why a flow-wrapper run could not be set up.
#[derive(Debug, Clone, PartialEq)]
pub enum FlowWrapperError {
    /// A length, rate or duration that must be finite and positive is not.
    InvalidParameter {
        /// The field.
        name: &'static str,
        /// The value given.
        value: f64,
    },
    /// The seal zone reaches over the start or end of the product cycle (mm of film).
    SealZoneOutsideCycle {
        /// Where it starts (mm after the mark).
        start_mm: f64,
        /// Where it ends (mm after the mark).
        end_mm: f64,
        /// The pitch (mm).
        pitch_mm: f64,
    },
    /// The seal zone is as long as the jaw's circumference or longer (mm).
    SealZoneLongerThanJaw {
        /// The seal zone (mm).
        seal_zone_mm: f64,
        /// The jaw's circumference (mm).
        circumference_mm: f64,
    },
    /// The jaw's cam did not validate.
    Cam(CamError),
    /// The master refused its configuration or a line rate.
    Master(MasterError),
    /// The film's gear refused its configuration.
    Gear(GearError),
    /// The run would be longer than the simulator's guard of 600 s (s).
    TooLong {
        /// The run's length so far (s).
        duration_s: f64,
    },
}

impl fmt::Display for FlowWrapperError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FlowWrapperError::InvalidParameter { name, value } => {
                write!(
                    f,
                    "flow wrapper {name} = {value} is not finite and positive"
                )
            }
            FlowWrapperError::SealZoneOutsideCycle {
                start_mm,
                end_mm,
                pitch_mm,
            } => write!(
                f,
                "seal zone {start_mm}..{end_mm} mm is not inside the product cycle 0..{pitch_mm} mm"
            ),
            FlowWrapperError::SealZoneLongerThanJaw {
                seal_zone_mm,
                circumference_mm,
            } => write!(
                f,
                "seal zone {seal_zone_mm} mm is not shorter than the jaw's circumference \
                 {circumference_mm} mm"
            ),
            FlowWrapperError::Cam(e) => write!(f, "jaw cam: {e}"),
            FlowWrapperError::Master(e) => write!(f, "master: {e}"),
            FlowWrapperError::Gear(e) => write!(f, "film gear: {e}"),
            FlowWrapperError::TooLong { duration_s } => {
                write!(f, "flow wrapper run longer than {duration_s} s")
            }
        }
    }
}

impl std::error::Error for FlowWrapperError {}

impl From<CamError> for FlowWrapperError {
    fn from(e: CamError) -> FlowWrapperError {
        FlowWrapperError::Cam(e)
    }
}

impl From<MasterError> for FlowWrapperError {
    fn from(e: MasterError) -> FlowWrapperError {
        FlowWrapperError::Master(e)
    }
}

impl From<GearError> for FlowWrapperError {
    fn from(e: GearError) -> FlowWrapperError {
        FlowWrapperError::Gear(e)
    }
}

/// What the master does in a run.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Profile {
    /// Start, run at `ppm` products per minute.
    Steady {
        /// Line rate (products per minute).
        ppm: f64,
    },
    /// Start, run at `from_ppm`, change to `to_ppm` on the master's ramp, run, stop.
    SpeedChange {
        /// First line rate (products per minute).
        from_ppm: f64,
        /// Second line rate (products per minute).
        to_ppm: f64,
    },
}

impl Profile {
    /// The four runs of the scenario: 60, 120, 200 ppm and 60 → 120 ppm.
    pub const STANDARD: [Profile; 4] = [
        Profile::Steady { ppm: 60.0 },
        Profile::Steady { ppm: 120.0 },
        Profile::Steady { ppm: 200.0 },
        Profile::SpeedChange {
            from_ppm: 60.0,
            to_ppm: 120.0,
        },
    ];
}

/// How long each part of a run lasts (s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Timing {
    /// After the master reaches a line rate, before measuring (s): the loops settle.
    pub settle_s: f64,
    /// Measured at each line rate (s).
    pub measure_s: f64,
}

impl Timing {
    /// The registered scenario's: 2 s to settle, 20 s measured (20 products at 60 ppm, 66 at
    /// 200 ppm).
    pub const STANDARD: Timing = Timing {
        settle_s: 2.0,
        measure_s: 20.0,
    };

    fn validate(&self) -> Result<(), FlowWrapperError> {
        if !(self.settle_s.is_finite() && self.settle_s >= 0.0) {
            return Err(FlowWrapperError::InvalidParameter {
                name: "settle_s",
                value: self.settle_s,
            });
        }
        if !(self.measure_s.is_finite() && self.measure_s > 0.0) {
            return Err(FlowWrapperError::InvalidParameter {
                name: "measure_s",
                value: self.measure_s,
            });
        }
        Ok(())
    }
}

/// The master's motion over a run, one state per control period (`states[k]` at `k * DT_S`),
/// and the periods measured.
#[derive(Debug, Clone, PartialEq)]
pub struct MasterRun {
    /// The master at each period's sample.
    pub states: Vec<MasterState>,
    /// Periods whose samples the cut and seal metrics take.
    pub measured: Range<usize>,
    /// Periods in which the master ramps from one line rate to the other (speed change only).
    pub ramp: Option<Range<usize>>,
}

/// The references of both axes over a run, one per period.
#[derive(Debug, Clone, PartialEq)]
pub struct References {
    /// The film roller (rad, from the gear's mm over the roller radius).
    pub film: Vec<AxisReference>,
    /// The jaw (rad, from the cam).
    pub jaw: Vec<AxisReference>,
}

/// Steps a master one period at a time and keeps its states.
struct Recorder {
    master: VirtualMaster,
    states: Vec<MasterState>,
    max_periods: usize,
}

impl Recorder {
    /// Steps until `done(master, number of states)` holds, within the run-length guard.
    fn until(
        &mut self,
        done: impl Fn(&VirtualMaster, usize) -> bool,
    ) -> Result<(), FlowWrapperError> {
        while !done(&self.master, self.states.len()) {
            if self.states.len() > self.max_periods {
                return Err(FlowWrapperError::TooLong {
                    duration_s: self.states.len() as f64 * DT_S,
                });
            }
            self.states.push(self.master.step(DT_S));
        }
        Ok(())
    }
}

/// The flow wrapper: its geometry, the jaw's validated cam, the master's configuration and
/// the two plants.
#[derive(Debug, Clone, PartialEq)]
pub struct FlowWrapper {
    geometry: Geometry,
    jaw_cam: CamTable,
    master: MasterConfig,
    jaw_plant: AxisParams,
    film_plant: AxisParams,
}

impl FlowWrapper {
    /// A machine with this geometry and the module doc's master, [`jaw_plant`] and
    /// [`film_plant`], after validating the geometry and the jaw's cam.
    pub fn new(geometry: Geometry) -> Result<FlowWrapper, FlowWrapperError> {
        geometry.validate()?;
        let jaw_cam = CamTable::new(&geometry.jaw_cam_file())?;
        let master = MasterConfig {
            pitch_mu: geometry.pitch_mm,
            velocity_max_mu_per_s: velocity_from_ppm(MAX_PPM, geometry.pitch_mm),
            ramp: Ramp {
                accel_mu_per_s2: MASTER_ACCEL_MM_PER_S2,
                jerk_mu_per_s3: Some(MASTER_JERK_MM_PER_S3),
            },
            quick_stop: Ramp {
                accel_mu_per_s2: MASTER_QUICK_STOP_MM_PER_S2,
                jerk_mu_per_s3: None,
            },
        };
        master.validate()?;
        Ok(FlowWrapper {
            geometry,
            jaw_cam,
            master,
            jaw_plant: jaw_plant(),
            film_plant: film_plant(),
        })
    }

    /// The machine of [`Geometry::STANDARD`].
    pub fn standard() -> Result<FlowWrapper, FlowWrapperError> {
        FlowWrapper::new(Geometry::STANDARD)
    }

    /// The geometry.
    pub fn geometry(&self) -> &Geometry {
        &self.geometry
    }

    /// The jaw's validated cam (rad over mm of film).
    pub fn jaw_cam(&self) -> &CamTable {
        &self.jaw_cam
    }

    /// The jaw's plant.
    pub fn jaw_plant(&self) -> &AxisParams {
        &self.jaw_plant
    }

    /// The film roller's plant.
    pub fn film_plant(&self) -> &AxisParams {
        &self.film_plant
    }

    /// The master's motion for `profile` with `timing` (module doc: the runs).
    pub fn master_run(
        &self,
        profile: Profile,
        timing: Timing,
    ) -> Result<MasterRun, FlowWrapperError> {
        timing.validate()?;
        let periods = |s: f64| (s / DT_S).round() as usize;
        let (n_settle, n_measure) = (periods(timing.settle_s), periods(timing.measure_s));
        let mut m = VirtualMaster::new(self.master)?;
        let (first, second) = match profile {
            Profile::Steady { ppm } => (("ppm", ppm), None),
            Profile::SpeedChange { from_ppm, to_ppm } => {
                (("from_ppm", from_ppm), Some(("to_ppm", to_ppm)))
            }
        };
        for (name, value) in std::iter::once(first).chain(second) {
            if !(value.is_finite() && value > 0.0) {
                return Err(FlowWrapperError::InvalidParameter { name, value });
            }
        }
        let first_ppm = first.1;
        m.set_ppm(first_ppm)?;
        m.start()?;
        let mut r = Recorder {
            states: vec![m.state()],
            master: m,
            max_periods: periods(MAX_RUN_S),
        };
        r.until(|m, _| m.status() == MasterStatus::AtVelocity)?;
        let measured_from = r.states.len() + n_settle;
        r.until(|_, n| n >= measured_from + n_measure)?;
        let Profile::SpeedChange { to_ppm, .. } = profile else {
            return Ok(MasterRun {
                measured: measured_from..r.states.len(),
                states: r.states,
                ramp: None,
            });
        };
        r.master.set_ppm(to_ppm)?;
        let ramp_from = r.states.len();
        r.until(|m, _| m.status() == MasterStatus::AtVelocity)?;
        let ramp_to = r.states.len();
        r.until(|_, n| n >= ramp_to + n_settle + n_measure)?;
        let measured_to = r.states.len();
        r.master.stop();
        r.until(|m, _| m.status() == MasterStatus::Standstill)?;
        let tail_to = r.states.len() + STOP_TAIL_PERIODS;
        r.until(|_, n| n >= tail_to)?;
        Ok(MasterRun {
            states: r.states,
            measured: measured_from..measured_to,
            ramp: Some(ramp_from..ramp_to),
        })
    }

    /// The axes' references over a master run: the film through a 1:1 gear engaged at
    /// standstill, in rad of the roller; the jaw from its cam.
    pub fn references(&self, run: &MasterRun) -> Result<References, FlowWrapperError> {
        let r_mm = self.geometry.roller_radius_mm;
        // The gear's limits are in the slave's units (mm/s, mm/s²); they bound only the
        // synchronisation, which at standstill takes no time.
        let film_limits = MotionLimits {
            velocity_radps: velocity_from_ppm(MAX_PPM, self.geometry.pitch_mm),
            accel_radps2: 10.0 * MASTER_ACCEL_MM_PER_S2,
            jerk_radps3: 10.0 * MASTER_JERK_MM_PER_S3,
        };
        let start = run.states.first().copied().unwrap_or_default();
        let mut gear = Gear::new(
            film_limits,
            SlaveSetpoint {
                position: start.position,
                ..SlaveSetpoint::default()
            },
        )?;
        gear.gear_in(GearRatio::new(1, 1)?);
        // Engaged at standstill: in sync at once, with the film's offset 0.
        gear.step(&start, DT_S)?;
        let mut film = Vec::with_capacity(run.states.len());
        let mut jaw = Vec::with_capacity(run.states.len());
        for (k, state) in run.states.iter().enumerate() {
            let sp = if k == 0 {
                gear.setpoint()
            } else {
                gear.step(state, DT_S)?.setpoint
            };
            film.push(AxisReference {
                position_rad: sp.position / r_mm,
                velocity_radps: sp.velocity / r_mm,
                accel_radps2: sp.acceleration / r_mm,
            });
            let j = self.jaw_cam.setpoint(state);
            jaw.push(AxisReference {
                position_rad: j.position,
                velocity_radps: j.velocity,
                accel_radps2: j.acceleration,
            });
        }
        Ok(References { film, jaw })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    const SHORT: Timing = Timing {
        settle_s: 0.5,
        measure_s: 1.0,
    };

    fn machine() -> FlowWrapper {
        FlowWrapper::standard().expect("the standard machine is valid")
    }

    #[test]
    fn the_standard_geometry_cuts_at_half_a_turn() {
        let g = Geometry::STANDARD;
        assert_eq!(g.validate(), Ok(()));
        assert_eq!(g.seal_zone_range_mm(), (100.0, 150.0));
        assert!((g.catch_up_slope_rad_per_mm() - (2.0 * PI - 1.0) / 200.0).abs() < 1e-15);
        assert!((g.cut_angle_rad() - PI).abs() < 1e-14);
        assert_eq!(g.ideal_cut_mm(3), 875.0);
        assert!(g.in_seal_zone(3.0 * 250.0 + 101.0) && !g.in_seal_zone(3.0 * 250.0 + 99.0));
        assert!(g.in_seal_zone(-250.0 + 125.0));
    }

    /// The jaw's table validates; it turns forwards all the way round; in the seal zone its
    /// surface moves with the film, outside it it moves faster; and it passes the cut angle once
    /// per product, at the cut offset, inside the seal zone.
    #[test]
    fn the_jaw_cam_validates_and_reaches_the_cut_angle_only_in_the_seal_zone() {
        let m = machine();
        let (g, cam) = (m.geometry(), m.jaw_cam());
        assert!((cam.displacement_per_cycle() - TAU).abs() < 1e-12);
        let seal = g.seal_slope_rad_per_mm();
        let mut crossings = Vec::new();
        let mut previous = cam.at(0.0).position;
        for i in 1..=25_000 {
            let master_mm = f64::from(i) * 0.01;
            let p = cam.at(master_mm);
            assert!(
                p.position > previous,
                "the jaw stops or reverses at {master_mm} mm"
            );
            if g.in_seal_zone(master_mm) {
                assert!((p.dpos_dmaster - seal).abs() < 1e-12, "at {master_mm} mm");
                assert_eq!(p.d2pos_dmaster2, 0.0);
            } else {
                assert!(p.dpos_dmaster > seal - 1e-12, "at {master_mm} mm");
            }
            if previous < g.cut_angle_rad() && g.cut_angle_rad() <= p.position {
                crossings.push(master_mm);
            }
            previous = p.position;
        }
        assert_eq!(crossings.len(), 1);
        assert!((crossings[0] - g.cut_offset_mm).abs() <= 0.01);
        assert!(g.in_seal_zone(crossings[0]));
        assert!((cam.at(g.cut_offset_mm).position - g.cut_angle_rad()).abs() < 1e-12);
    }

    #[test]
    fn bad_geometry_is_refused_with_its_reason() {
        let with = |f: fn(&mut Geometry)| {
            let mut g = Geometry::STANDARD;
            f(&mut g);
            FlowWrapper::new(g).unwrap_err()
        };
        assert_eq!(
            with(|g| g.pitch_mm = f64::NAN).to_string(),
            "flow wrapper pitch_mm = NaN is not finite and positive"
        );
        assert!(matches!(
            with(|g| g.roller_radius_mm = 0.0),
            FlowWrapperError::InvalidParameter {
                name: "roller_radius_mm",
                ..
            }
        ));
        for offset in [10.0, 240.0] {
            let mut g = Geometry::STANDARD;
            g.cut_offset_mm = offset;
            assert!(matches!(
                FlowWrapper::new(g),
                Err(FlowWrapperError::SealZoneOutsideCycle { .. })
            ));
        }
        assert!(matches!(
            with(|g| g.jaw_radius_mm = 5.0),
            FlowWrapperError::SealZoneLongerThanJaw { .. }
        ));
    }

    #[test]
    fn a_steady_run_measures_at_the_line_rate() {
        let run = machine()
            .master_run(Profile::Steady { ppm: 120.0 }, SHORT)
            .unwrap();
        assert_eq!(run.measured.len(), 1000);
        assert_eq!(run.measured.end, run.states.len());
        assert_eq!(run.ramp, None);
        // 500 mm/s at 500 mm/s² with 0.1 s of jerk: at speed after 1.1 s (within a step's
        // rounding), then 0.5 s to settle.
        let at_speed = run.measured.start - 500 - 1;
        assert!((1100..=1101).contains(&at_speed), "{at_speed}");
        assert!(run.states[at_speed - 1].velocity < 500.0);
        assert_eq!(run.states[at_speed].velocity, 500.0);
        for s in &run.states[run.measured.clone()] {
            assert_eq!((s.velocity, s.acceleration), (500.0, 0.0));
        }
    }

    #[test]
    fn a_speed_change_ramps_inside_the_measured_part_and_stops_after_it() {
        let run = machine()
            .master_run(
                Profile::SpeedChange {
                    from_ppm: 60.0,
                    to_ppm: 120.0,
                },
                SHORT,
            )
            .unwrap();
        let ramp = run.ramp.clone().expect("a ramp");
        assert!(run.measured.start < ramp.start && ramp.end < run.measured.end);
        assert_eq!(run.states[ramp.start - 1].velocity, 250.0);
        assert_eq!(run.states[ramp.end - 1].velocity, 500.0);
        // 250 mm/s at 500 mm/s² with 0.1 s of jerk: 0.6 s.
        assert_eq!(ramp.len(), 600);
        assert!(run.states[ramp.clone()]
            .iter()
            .all(|s| s.acceleration > 0.0 || s.velocity == 500.0));
        for s in &run.states[ramp.end..run.measured.end] {
            assert_eq!(s.velocity, 500.0);
        }
        assert!(run.states[run.measured.end].velocity < 500.0);
        assert_eq!(run.states.last().map(|s| s.velocity), Some(0.0));
    }

    #[test]
    fn bad_line_rates_and_timings_are_refused() {
        let m = machine();
        for ppm in [0.0, -60.0, f64::NAN] {
            assert!(matches!(
                m.master_run(Profile::Steady { ppm }, SHORT),
                Err(FlowWrapperError::InvalidParameter { name: "ppm", .. })
            ));
        }
        assert!(matches!(
            m.master_run(Profile::Steady { ppm: 300.0 }, SHORT),
            Err(FlowWrapperError::Master(
                MasterError::VelocityOutOfRange { .. }
            ))
        ));
        assert!(matches!(
            m.master_run(
                Profile::SpeedChange {
                    from_ppm: 60.0,
                    to_ppm: f64::INFINITY
                },
                SHORT
            ),
            Err(FlowWrapperError::InvalidParameter { name: "to_ppm", .. })
        ));
        for timing in [
            Timing {
                measure_s: 0.0,
                ..SHORT
            },
            Timing {
                settle_s: f64::NAN,
                ..SHORT
            },
        ] {
            assert!(matches!(
                m.master_run(Profile::Steady { ppm: 60.0 }, timing),
                Err(FlowWrapperError::InvalidParameter { .. })
            ));
        }
        assert!(matches!(
            m.master_run(
                Profile::Steady { ppm: 60.0 },
                Timing {
                    measure_s: 1e6,
                    ..SHORT
                }
            ),
            Err(FlowWrapperError::TooLong { .. })
        ));
    }

    /// The film follows the master 1:1 from the start (the gear engaged at standstill has no
    /// offset), in rad of the roller; the jaw's reference is its cam's setpoint.
    #[test]
    fn references_come_from_the_gear_and_the_cam() {
        let m = machine();
        let run = m
            .master_run(
                Profile::SpeedChange {
                    from_ppm: 60.0,
                    to_ppm: 120.0,
                },
                SHORT,
            )
            .unwrap();
        let refs = m.references(&run).unwrap();
        assert_eq!(refs.film.len(), run.states.len());
        let r = m.geometry().roller_radius_mm;
        for (k, s) in run.states.iter().enumerate() {
            let f = refs.film[k];
            assert!((f.position_rad * r - s.position).abs() < 1e-9, "period {k}");
            assert!((f.velocity_radps * r - s.velocity).abs() < 1e-9);
            assert!((f.accel_radps2 * r - s.acceleration).abs() < 1e-9);
            let j = m.jaw_cam().setpoint(s);
            assert_eq!(
                (j.position, j.velocity, j.acceleration),
                (
                    refs.jaw[k].position_rad,
                    refs.jaw[k].velocity_radps,
                    refs.jaw[k].accel_radps2
                )
            );
        }
    }

    #[test]
    fn the_plants_are_the_preset_with_their_inertia() {
        let (jaw, film, preset) = (jaw_plant(), film_plant(), AxisParams::packaging_axis());
        assert!((jaw.inertia_kgm2() - JAW_INERTIA_KGM2).abs() < 1e-15);
        assert!((film.inertia_kgm2() - FILM_INERTIA_KGM2).abs() < 1e-15);
        for p in [jaw, film] {
            assert!((p.m0 / p.n0 - preset.m0 / preset.n0).abs() < 1e-15);
            assert_eq!(
                (p.command_limit, p.counts_per_rev, p.friction),
                (preset.command_limit, preset.counts_per_rev, preset.friction)
            );
        }
    }
}
