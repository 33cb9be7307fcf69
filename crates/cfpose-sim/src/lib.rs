//! The grasp experiment of the Correlation Fusion paper (section IV-E, Table IV) on a real
//! rigid-body engine (rapier3d): an object dropped on a table settles under gravity, a camera
//! renders it, a pose estimate (behind [`Perception`]) picks an antipodal parallel-jaw grasp,
//! and a two-finger gripper with motor-driven prismatic fingers tries to lift the object at its
//! true pose. `cfpose grasp` runs it; see README.md.
//!
//! Frames: world z up, the table top at z = 0; object poses are model -> world unless named
//! `cam_t_obj`. Metres, radians, kilograms, seconds, newtons. Nothing here depends on libtorch:
//! the pose estimator enters through [`Perception`].
//!
//! - [`physics`]: the rapier world (table, object from its convex hull or decomposition),
//!   settling, and the gripper's execution.
//! - [`grasp`]: antipodal grasp planning in the object frame and the choice under a pose.
//! - [`masses`]: real object masses from a file (the dataset's), instead of a density.
//! - [`trial`]: one trial (settle, render, perceive, plan, execute), the protocol and sweeps.
//! - [`report`]: the table, the JSON of every trial, the error curves and the picture strip.

pub mod error;
pub mod grasp;
pub mod masses;
pub mod physics;
pub mod report;
pub mod trial;

pub use error::{Result, SimError};
pub use grasp::{ChosenGrasp, Grasp, GraspSet, GripperGeometry, PlannerConfig, plan_grasps};
pub use masses::{Masses, assign_masses, read_masses};
pub use physics::{CollisionShape, ExecutionOutcome, FailureReason, PhysicsConfig};
pub use trial::{
    ClutterConfig, ClutterRecord, GroundTruth, InjectedError, Observation, Perception, Placement,
    SimObject, TrialConfig, TrialOutput, TrialRecord, run_trial, run_trial_among, run_trials,
    run_trials_among,
};
