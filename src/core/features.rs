//! Pose features: a `Clip` becomes a pose matrix `(n_frames, n_dims)`, one
//! row per frame, in the layout described by [`FeatureLayout`].
//!
//! This module owns the choice of what a "pose" is (which channels, how
//! angles are encoded, heading removal, optional positions and velocities)
//! and the pose distance that goes with it. It never performs IO and knows
//! nothing about the stages that consume the matrix.
//!
//! Decisions, measured on the Bandai Namco sample (`../shared/data`):
//! - **Position channels are never angle features.** In those 350 files every
//!   joint has 6 channels, but every non-root position channel is constant
//!   and equal to the joint's OFFSET (checked over all 55,617 frames); the
//!   translation lives in `Hips` (below a dummy `joint_Root` whose 6 channels
//!   are all zero). A per-clip "does this channel move" test would give clips
//!   of one skeleton different dimensions, so the rule is structural: all
//!   position channels are left out, and where the body is enters only
//!   through the optional `positions` block (root-relative, heading-free).
//! - **Rotation channels are kept as they are in the file**, one dimension
//!   (Degrees) or two (SinCos) per channel, in file order, including
//!   channels that happen to be constant (they add nothing to a distance).
//! - **Heading** (`drop_heading`): the *body root* is `fk::body_root`, the
//!   first joint going down from the ROOT with two or more child joints
//!   (Bandai: `Hips`, under the dummy `joint_Root`). Its world rotation is
//!   the product of the rotations of the chain ROOT..body root, split by a
//!   swing-twist decomposition about the world vertical (+Y):
//!   `q = twist(Y, heading) * swing`. The swing is exactly invariant under a
//!   left multiplication by any rotation about Y (proved in
//!   [`split_heading`]), so a clip turned to face elsewhere gives the same
//!   features. The chain's rotation channels are replaced by the swing as
//!   three Euler angles in the body root's own channel order (ZXY for
//!   Bandai; ZXY also when the body root lacks three distinct rotation
//!   axes). Undefined only for a half turn about a horizontal axis (the body
//!   upside down), where the heading is taken as 0.
//! - **Positions** (`positions`): `fk::positions_in_root_frame` (every
//!   joint relative to the body root, turned by minus its heading, so they
//!   are heading-free whatever `drop_heading` says), divided by the
//!   skeleton's reach (longest bone chain from the body root; 98.6 cm for
//!   Bandai) and multiplied by 180/pi, so a joint moving by a small angle
//!   `d` at the end of the reach moves by about `d` "degrees".
//! - **Velocities**: central differences over time (shorter at the ends),
//!   per second, of every other block; Degrees differences wrap. They are
//!   plain linear dimensions: only the angle block wraps in the distance.
//!   `velocity_span` takes them over a fixed time each side (1/30 s in the
//!   default preset) instead of one frame, so a 120 fps clip's are not four
//!   times as noisy as a 30 fps clip's. `jump_ratio` takes the smaller
//!   one-sided difference where the two sides disagree (a jump in the
//!   poses, not a movement).
//! - **Root motion** (`root_motion`): how the body travels and turns, the
//!   part of a motion that root-relative poses cannot see (walk against
//!   run, turn left against right): the body root's velocity in its own
//!   heading frame (lateral, vertical, forward; over the reach, times
//!   180/pi, per second, as the position velocities) and its heading rate
//!   (degrees per second, wrapped), central differences as above. Heading-
//!   and place-free whatever `drop_heading` says.
//!
//! - **Angles are optional** (`angles`): for DTW re-ranking, positions and
//!   their velocities without any angle beat every angle-based set
//!   measured ([`FeatureParams::reranking`]); Euler-angle derivatives are
//!   noisy (their block's variance is 20 times the angles').
//!
//! - **Body** (`body`): `skeleton` takes the positions (and root motion)
//!   from every joint of the clip's own skeleton, as above, so the layout
//!   belongs to one skeleton. `canonical` takes them from the 21 joints of
//!   the canonical body (`rig::map_clip`, `rig::canonical_positions`: Y-up,
//!   in leg lengths), relative to the pelvis and turned by minus the body's
//!   heading read from the hip line ([`body_heading`]), divided by
//!   [`CANONICAL_REACH`] (the Bandai rig's reach in leg lengths, so its
//!   magnitudes and the weights stay those of `skeleton`) and times 180/pi:
//!   one layout for every rig that maps, and a clip retargeted onto another
//!   rig gives the same features. Angles are skeleton-bound: `check`
//!   refuses them with `canonical`. `origin` adds the world origin as a
//!   22nd point (what a dummy ROOT at the origin, Bandai's `joint_Root`,
//!   gives the skeleton body; see [`FeatureParams::canonical`]).
//!   `proportions` rebuilds every pose on the Bandai rig's bone lengths and
//!   limb attachments ([`CANONICAL_BONE_LENGTHS`],
//!   [`CANONICAL_ATTACHMENTS`]), so a rig's shape (CMU's shoulders sit
//!   twice as wide against its legs) does not set its clips apart;
//!   `trajectory` adds where the pelvis was and will be around each frame,
//!   a room-free stand-in for `origin`.
//!
//! Row layout: `[angles | positions | velocities | root motion]`, see
//! [`FeatureLayout`]. Root motion measured no gain on the Bandai sample at
//! weights 0.1-0.5 s on top of positions and velocities.

use std::f64::consts::PI;

use nalgebra::{Matrix3, Quaternion, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::core::bvh::{Channel, Clip, Skeleton, fk};
use crate::core::matrix::{Rows, ShapeError};
use crate::core::rig::{self, CanonicalJoint, RigError};

/// Degrees per radian: the SinCos block is scaled by this so that a small
/// angle difference of `d` degrees gives a squared distance of about `d^2`,
/// as in the paper's wrapped distance.
const SINCOS_SCALE: f64 = 180.0 / PI;

/// How each rotation angle becomes feature values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AngleEncoding {
    /// The paper: the raw angle in degrees; the pose distance wraps each
    /// difference around the circle ([`FeatureLayout::sq_distance`]).
    Degrees,
    /// `(180/pi) * (sin a, cos a)`: plain squared Euclidean distance then
    /// equals `4 (180/pi)^2 sin^2(d/2)`, which is `d^2` (degrees) for small
    /// differences `d` and needs no wrapping.
    SinCos,
}

/// Whose joints the position block is made of.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Body {
    /// Every joint of the clip's own skeleton: the layout depends on the
    /// skeleton, so only clips of one skeleton compare. Settings recorded
    /// before the option existed read as this.
    #[default]
    Skeleton,
    /// The 21 joints of the canonical body (`core::rig`): the layout is the
    /// same for every skeleton that maps, so clips of any rig compare.
    /// Positions only: angles are skeleton-bound and refused with it.
    Canonical,
}

/// Unchecked feature options, as recorded in a collection's settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FeatureParams {
    /// The joints of the position block (and of root motion).
    pub body: Body,
    /// The angle block; `false` leaves it out (then `encoding`,
    /// `drop_heading` and `angle_weight` have no effect), for pose
    /// features made of positions alone.
    pub angles: bool,
    pub encoding: AngleEncoding,
    /// Remove the body root's rotation about the vertical axis.
    pub drop_heading: bool,
    /// Multiplies the angle block.
    pub angle_weight: f64,
    /// Add every joint's position (forward kinematics) in the body root's
    /// heading-free frame, divided by the skeleton's reach and expressed in
    /// "degrees" (times 180/pi): a limb of the skeleton's reach turned by a
    /// small angle `d` moves its end by about `d` in these units.
    pub positions: bool,
    pub position_weight: f64,
    /// Add the time derivative of every other block (per second, so clips
    /// of different frame rates compare), times `velocity_weight`.
    pub velocities: bool,
    /// In seconds: 0.1 weighs a pose against its change over 100 ms.
    pub velocity_weight: f64,
    /// Add the body root's heading-frame velocity and heading rate (4
    /// dimensions), times `root_motion_weight`.
    pub root_motion: bool,
    /// In seconds, as `velocity_weight`.
    pub root_motion_weight: f64,
    /// With `Body::Canonical` only: the world origin as one more point of
    /// the position block, in the body's pelvis-relative, heading-free frame
    /// (3 dimensions, and their velocities). The skeleton body has that
    /// point whenever the file's ROOT is a dummy joint at the origin above
    /// the hips (the Bandai `joint_Root`): it tells where the actor stands
    /// and faces in the capture room.
    pub origin: bool,
    /// With `Body::Canonical` only: the direction of each of the 20 bones
    /// of the canonical body (parent joint to joint, a unit vector in the
    /// pelvis' heading-free frame, in "degrees", times `bone_weight`): a
    /// bone turned by `d` moves by `d` whatever its length or its place in
    /// the chain, so the spine, neck and shoulders weigh as much as the
    /// hands; joint positions weigh each bone by its length and by how far
    /// from the pelvis it sits.
    pub bones: bool,
    pub bone_weight: f64,
    /// With `Body::Canonical` only: rebuild the canonical joints from the
    /// pelvis out along each bone's direction with the canonical body's bone
    /// lengths ([`CANONICAL_BONE_LENGTHS`], the Bandai rig's in leg
    /// lengths), so the position block carries the motion and not the rig's
    /// proportions (shoulder width, arm and torso length against the leg):
    /// dividing by the leg length alone leaves those, and they separate a
    /// clip from every clip of another studio's rig more than its motion
    /// does.
    pub proportions: bool,
    /// In seconds: the time each side of a frame that the velocity and
    /// root-motion blocks take their differences over, in whole frames (the
    /// nearest, at least one), so clips of every frame rate get the same
    /// smoothing. `None`: one frame, whatever the rate (settings stored
    /// before the option read as this). A difference over one frame of a
    /// 120 fps capture holds four times the marker jitter of a 30 fps one:
    /// it made a 120 fps CMU walk the farthest clip from every Bandai walk.
    pub velocity_span: Option<f64>,
    /// With `Body::Canonical` only, in seconds: where the pelvis was this
    /// long before the frame and will be this long after it (clamped to
    /// the clip), as two more points of the position block in the frame's
    /// pelvis-relative, heading-free frame: the path's shape and the
    /// turning around the frame, wherever the room's origin is.
    pub trajectory: Option<f64>,
    /// Where the differences before and after a frame disagree by more
    /// than this ratio (their norms over the whole velocity block), the
    /// velocity is the smaller one-sided difference alone: a jump in the
    /// poses (two takes joined, a dropped frame, a marker swap) is not a
    /// movement, and a central difference across it gave the frames at
    /// the jump a velocity no frame of a recorded motion has. `None`: the
    /// central difference everywhere (settings stored before the option
    /// read as this).
    pub jump_ratio: Option<f64>,
}

impl Default for FeatureParams {
    /// SinCos angles with the heading dropped, plus heading-free joint
    /// positions: facing elsewhere should not change what a motion is, and
    /// the positions give back what the heading carried about turning. On
    /// the Bandai sample (DTW, 5 folds) this is the best set measured: P@10
    /// 0.74 / mAP 0.69, against 0.70 / 0.56 for angles with the heading
    /// kept and 0.56 / 0.45 for angles with it dropped.
    fn default() -> Self {
        Self {
            body: Body::Skeleton,
            angles: true,
            encoding: AngleEncoding::SinCos,
            drop_heading: true,
            angle_weight: 1.0,
            positions: true,
            position_weight: 1.0,
            velocities: false,
            velocity_weight: 0.1,
            root_motion: false,
            root_motion_weight: 0.1,
            origin: false,
            bones: false,
            bone_weight: 1.0,
            proportions: false,
            velocity_span: None,
            trajectory: None,
            jump_ratio: None,
        }
    }
}

impl FeatureParams {
    /// Points (three dimensions each) of a canonical position block: the
    /// joints, the origin and the two trajectory points (with positions),
    /// the bones.
    fn canonical_points(&self) -> usize {
        let extra = usize::from(self.origin) + 2 * usize::from(self.trajectory.is_some());
        (rig::JOINT_COUNT + extra) * usize::from(self.positions)
            + BONES.len() * usize::from(self.bones)
    }

    /// The paper's poses: raw rotation angles in degrees, nothing else.
    pub fn paper() -> Self {
        Self {
            encoding: AngleEncoding::Degrees,
            drop_heading: false,
            positions: false,
            velocities: false,
            ..Self::default()
        }
    }

    /// The measured best features for DTW re-ranking (`core::seqdist`):
    /// heading-free joint positions and their velocities, no angles, the
    /// velocities weighed over 0.5 s. On the Bandai sample (DTW band 0.1 at
    /// 15 Hz, 5 folds, seeds 0-2): P@10 0.848, mAP 0.737, cross-style P@10
    /// 0.813, against 0.731 / 0.682 / 0.740 for the default features and
    /// 0.697 / 0.555 / 0.700 for sin/cos angles with the heading kept.
    /// Every velocity weight from 0.25 to 1 s gives P@10 0.81-0.86, mAP
    /// 0.69-0.75, cross 0.81-0.82. Angles hurt: positions alone give 0.771
    /// / 0.743, and adding angle velocities (noisy Euler derivatives) costs
    /// mAP.
    pub fn reranking() -> Self {
        Self {
            angles: false,
            positions: true,
            velocities: true,
            velocity_weight: 0.5,
            ..Self::default()
        }
    }

    /// [`Self::reranking`] on the canonical body (`Body::Canonical`): the
    /// same blocks and weights, the positions those of the 21 canonical
    /// joints and the world origin (`origin`), so clips of every rig that
    /// maps compare. On the Bandai sample (`motiondb eval`, default preset
    /// with these as pose and re-ranking features) P@10 0.885, mAP 0.802,
    /// cross-style P@10 0.819, against 0.881 / 0.799 / 0.816 for the
    /// skeleton body (0.885 / 0.796 / 0.816 before `proportions`; the
    /// `velocity_span` of one 30 fps frame changes nothing on that 30 fps
    /// sample). Without `origin` the figures fall to 0.744 / 0.620 /
    /// 0.694 (the skeleton body without its `joint_Root` point: 0.752 /
    /// 0.624 / 0.696), and root motion gets only part of that back (weight
    /// 1 s: 0.839 / 0.691 / 0.790): the sample's takes of one cell start
    /// at about the same place and facing in the room. For a library whose
    /// files come from several studios (each with its own origin), `origin:
    /// false` with `trajectory: 3` is the measured rig- and room-free
    /// choice: 0.881 / 0.775 / 0.805 on the sample (cross-style mAP 0.751
    /// against 0.779), and in a collection of the sample and CMU-rig walks
    /// the Bandai walks rank a CMU walk behind 9 clips of other contents
    /// (median) instead of 21 (docs/EVALUATION.md). With `bones` (weight
    /// 0.5) as well: 0.889 / 0.792 / 0.842, cross-style mAP 0.774, but a
    /// third more query CPU and 45 clips of other contents ahead.
    ///
    /// Bone directions (`bones`) are off here: as pose features (weight
    /// 0.5, with a 16-D embedding) they raise P@10 0.885 -> 0.894,
    /// cross-style P@10 0.816 -> 0.837 and recognition at 3 states 0.914 ->
    /// 0.977, but cost a third more query CPU (the nearest landmarks in 252
    /// dimensions). The default preset's re-ranking features add them at
    /// weight 0.25 for a collection of one skeleton only
    /// (`RerankSettings::default`, docs/EVALUATION.md).
    pub fn canonical() -> Self {
        Self {
            body: Body::Canonical,
            origin: true,
            proportions: true,
            velocity_span: Some(1.0 / 30.0),
            jump_ratio: Some(JUMP_RATIO),
            ..Self::reranking()
        }
    }

    pub fn check(&self) -> Result<CheckedFeatureParams, FeatureError> {
        if self.body == Body::Canonical && self.angles {
            return Err(FeatureError::CanonicalAngles);
        }
        let weights = [
            ("angle_weight", self.angle_weight, self.angles),
            ("position_weight", self.position_weight, self.positions),
            ("bone_weight", self.bone_weight, self.bones),
            ("velocity_weight", self.velocity_weight, self.velocities),
            (
                "root_motion_weight",
                self.root_motion_weight,
                self.root_motion,
            ),
        ];
        for (name, value, used) in weights {
            if used && !(value.is_finite() && value > 0.0) {
                return Err(FeatureError::InvalidWeight { name, value });
            }
        }
        for (name, value) in [
            ("velocity_span", self.velocity_span),
            ("trajectory", self.trajectory),
        ] {
            if let Some(value) = value
                && !(value.is_finite() && value > 0.0)
            {
                return Err(FeatureError::InvalidWeight { name, value });
            }
        }
        if let Some(value) = self.jump_ratio
            && !(value.is_finite() && value > 1.0)
        {
            return Err(FeatureError::InvalidJumpRatio(value));
        }
        Ok(CheckedFeatureParams {
            params: self.clone(),
            overrides: None,
        })
    }
}

/// Feature options that passed [`FeatureParams::check`].
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedFeatureParams {
    params: FeatureParams,
    /// The collection's joint overrides for mapping skeletons onto the
    /// canonical body (`IndexSettings::rig`); `None`: names and structure.
    overrides: Option<rig::Overrides>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum FeatureError {
    #[error("feature option {name} must be positive and finite, got {value}")]
    InvalidWeight { name: &'static str, value: f64 },
    #[error("feature option jump_ratio must be finite and above 1, got {0}")]
    InvalidJumpRatio(f64),
    #[error("no angles (or no rotation channels) and no positions: no features")]
    NoDimensions,
    #[error("the skeleton has no joints")]
    NoJoints,
    #[error("the clip's motion does not hold frames x channel_count values")]
    MotionShape,
    #[error(
        "angles are skeleton-bound: the canonical body (features.body = canonical) takes positions only (set angles to false)"
    )]
    CanonicalAngles,
    #[error(transparent)]
    Rig(#[from] RigError),
    #[error("a feature value is not finite (frame {frame})")]
    NonFinite { frame: usize },
    #[error(transparent)]
    Shape(#[from] ShapeError),
}

/// Where a feature row's dimensions come from, computed from the skeleton
/// alone, so every clip of one skeleton has the same layout.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureLayout {
    body: Body,
    sources: Vec<AngleSource>,
    encoding: AngleEncoding,
    angle_weight: f64,
    /// Joints of the chain ROOT..body root, top first (empty if the skeleton
    /// has no rotation to split).
    chain: Vec<usize>,
    swing_order: [usize; 3],
    angle_dims: usize,
    /// Positions, with the bone directions as its last `bone_dims`.
    position_dims: usize,
    bone_dims: usize,
    velocity_dims: usize,
    root_motion_dims: usize,
}

/// Dimensions of the root-motion block: lateral, vertical and forward
/// velocity, heading rate.
const ROOT_MOTION_DIMS: usize = 4;

/// One angle of the angle block.
#[derive(Debug, Clone, Copy, PartialEq)]
enum AngleSource {
    /// A rotation channel, by its index within a frame.
    Channel(usize),
    /// Component `k` of the swing's Euler angles (`drop_heading`).
    Swing(usize),
}

impl FeatureLayout {
    /// Whether only clips of the skeleton the layout was made for fit it
    /// (`Body::Skeleton`); a canonical-body layout fits every skeleton that
    /// maps onto the canonical body.
    pub fn skeleton_bound(&self) -> bool {
        self.body == Body::Skeleton
    }

    pub fn n_dims(&self) -> usize {
        self.angle_dims + self.position_dims + self.velocity_dims + self.root_motion_dims
    }

    /// The leading dimensions that hold angles (one per angle for Degrees,
    /// two for SinCos).
    pub fn angle_dims(&self) -> usize {
        self.angle_dims
    }

    pub fn position_dims(&self) -> usize {
        self.position_dims
    }

    pub fn velocity_dims(&self) -> usize {
        self.velocity_dims
    }

    /// The trailing root-motion dimensions (4, or 0 when not asked for).
    pub fn root_motion_dims(&self) -> usize {
        self.root_motion_dims
    }

    /// The period of the angle dimensions when they wrap (Degrees: 360 times
    /// the angle weight), `None` when the encoding needs no wrapping.
    pub fn period(&self) -> Option<f64> {
        match self.encoding {
            AngleEncoding::Degrees => Some(360.0 * self.angle_weight),
            AngleEncoding::SinCos => None,
        }
    }

    /// The pose distance: for Degrees the paper's
    /// `sum_k min(|d_k|, P - |d_k|)^2` over the angle dimensions, plain
    /// squared differences everywhere else.
    pub fn sq_distance(&self, a: &[f64], b: &[f64]) -> f64 {
        debug_assert_eq!(a.len(), b.len());
        let split = self.angle_dims.min(a.len()).min(b.len());
        let (wrapped, rest): (f64, f64) = match self.period() {
            Some(p) => (
                a[..split]
                    .iter()
                    .zip(&b[..split])
                    .map(|(x, y)| sq(wrap_diff(x - y, p)))
                    .sum(),
                a[split..]
                    .iter()
                    .zip(&b[split..])
                    .map(|(x, y)| sq(x - y))
                    .sum(),
            ),
            None => (0.0, a.iter().zip(b).map(|(x, y)| sq(x - y)).sum()),
        };
        wrapped + rest
    }
}

impl CheckedFeatureParams {
    /// These options mapping canonical-body skeletons with `overrides` (no
    /// overrides when it is empty).
    pub fn with_overrides(mut self, overrides: &rig::Overrides) -> Self {
        self.overrides = (!overrides.joints.is_empty()).then(|| overrides.clone());
        self
    }

    pub fn params(&self) -> &FeatureParams {
        &self.params
    }

    /// The layout every clip of `skeleton` gets; with `Body::Canonical`
    /// the same for every skeleton (`skeleton` is not read).
    pub fn layout(&self, skeleton: &Skeleton) -> Result<FeatureLayout, FeatureError> {
        let p = &self.params;
        if p.body == Body::Canonical {
            if !p.positions && !p.bones {
                return Err(FeatureError::NoDimensions);
            }
            return Ok(self.canonical_layout());
        }
        if skeleton.joints.is_empty() {
            return Err(FeatureError::NoJoints);
        }
        // Without angles there is no chain rotation to split.
        let chain = if p.drop_heading && p.angles {
            body_chain(skeleton)
        } else {
            Vec::new()
        };
        let body = chain.last().copied();
        let swing_order = body
            .and_then(|b| rotation_order(&skeleton.joints[b].channels))
            .unwrap_or([2, 0, 1]);
        let mut sources = Vec::new();
        let joints = if p.angles { &skeleton.joints[..] } else { &[] };
        for (j, joint) in joints.iter().enumerate() {
            if chain.contains(&j) {
                if Some(j) == body {
                    sources.extend((0..3).map(AngleSource::Swing));
                }
                continue;
            }
            for (c, ch) in joint.channels.iter().enumerate() {
                if ch.is_rotation() {
                    sources.push(AngleSource::Channel(joint.channel_start + c));
                }
            }
        }
        let per_angle = match p.encoding {
            AngleEncoding::Degrees => 1,
            AngleEncoding::SinCos => 2,
        };
        let angle_dims = sources.len() * per_angle;
        let position_dims = if p.positions {
            3 * skeleton.joints.len()
        } else {
            0
        };
        let velocity_dims = if p.velocities {
            angle_dims + position_dims
        } else {
            0
        };
        if angle_dims + position_dims == 0 {
            return Err(FeatureError::NoDimensions);
        }
        Ok(FeatureLayout {
            body: Body::Skeleton,
            sources,
            encoding: p.encoding,
            angle_weight: p.angle_weight,
            chain,
            swing_order,
            angle_dims,
            position_dims,
            bone_dims: 0,
            velocity_dims,
            root_motion_dims: if p.root_motion { ROOT_MOTION_DIMS } else { 0 },
        })
    }

    /// `[positions (3 x 21) | velocities (3 x 21) | root motion (4)]`, the
    /// blocks asked for (positions always: `layout` refuses a canonical
    /// body without them); no angles (`check` refuses them).
    fn canonical_layout(&self) -> FeatureLayout {
        let p = &self.params;
        let points = p.canonical_points();
        let position_dims = 3 * points;
        FeatureLayout {
            body: Body::Canonical,
            sources: Vec::new(),
            encoding: p.encoding,
            angle_weight: p.angle_weight,
            chain: Vec::new(),
            swing_order: [2, 0, 1],
            angle_dims: 0,
            position_dims,
            bone_dims: 3 * BONES.len() * usize::from(p.bones),
            velocity_dims: if p.velocities { position_dims } else { 0 },
            root_motion_dims: if p.root_motion { ROOT_MOTION_DIMS } else { 0 },
        }
    }

    /// When `other` is these parameters without bone directions (the
    /// canonical body, the same joint overrides), the columns of this
    /// layout's rows that hold `other`'s rows, in order: `other`'s features
    /// of a clip are then these features' columns, the same bits, from one
    /// forward-kinematics pass for both (the velocities' jump rule reads
    /// the positions only, not the bone directions). `None` otherwise.
    pub fn columns_of(
        &self,
        layout: &FeatureLayout,
        other: &CheckedFeatureParams,
        other_layout: &FeatureLayout,
    ) -> Option<Vec<usize>> {
        let without = FeatureParams {
            bones: false,
            bone_weight: other.params.bone_weight,
            ..self.params.clone()
        };
        let shared = self.params.body == Body::Canonical
            && self.params.bones
            && !other.params.bones
            && without == other.params
            && self.overrides == other.overrides
            && layout.bone_dims > 0
            && other_layout.bone_dims == 0;
        if !shared {
            return None;
        }
        let (p, b) = (other_layout.position_dims, layout.bone_dims);
        let mut cols: Vec<usize> = (0..p).collect();
        let mut at = p + b;
        if layout.velocity_dims > 0 {
            cols.extend(at..at + p);
            at += p + b;
        }
        cols.extend(at..at + layout.root_motion_dims);
        (cols.len() == other_layout.n_dims() && at + layout.root_motion_dims == layout.n_dims())
            .then_some(cols)
    }

    /// The pose matrix `(n_frames, n_dims)` of `clip`.
    pub fn extract(&self, clip: &Clip) -> Result<Rows, FeatureError> {
        let layout = self.layout(&clip.skeleton)?;
        self.extract_with(&layout, clip)
    }

    /// As [`Self::extract`] with a layout computed once for the skeleton.
    pub fn extract_with(&self, layout: &FeatureLayout, clip: &Clip) -> Result<Rows, FeatureError> {
        let p = &self.params;
        let n_ch = clip.skeleton.channel_count;
        if clip.motion.len()
            != clip
                .frames
                .checked_mul(n_ch)
                .ok_or(FeatureError::MotionShape)?
        {
            return Err(FeatureError::MotionShape);
        }
        let base_dims = layout.angle_dims + layout.position_dims;
        // With the canonical body: its positions and root track, from one
        // mapping and one forward-kinematics pass.
        let (canonical, canonical_root) = match layout.body {
            Body::Skeleton => (None, None),
            Body::Canonical => {
                let (pos, track) = self.canonical(clip)?;
                (Some(pos), Some(track))
            }
        };
        // (n_frames, base_dims): angles then positions; velocities follow.
        let mut base = Vec::with_capacity(clip.frames * base_dims);
        let positions = match canonical {
            Some(pos) => Some(pos),
            None if p.positions => Some(self.positions(clip)?),
            None => None,
        };
        for f in 0..clip.frames {
            let frame = clip.frame(f);
            let swing = if layout.chain.is_empty() {
                [0.0; 3]
            } else {
                let q = chain_rotation(&clip.skeleton, &layout.chain, frame);
                let (_, swing) = split_heading(&q);
                euler_from_matrix(swing.to_rotation_matrix().matrix(), layout.swing_order)
                    .map(f64::to_degrees)
            };
            for src in &layout.sources {
                let deg = match *src {
                    AngleSource::Channel(c) => f64::from(frame[c]),
                    AngleSource::Swing(k) => swing[k],
                };
                match p.encoding {
                    AngleEncoding::Degrees => base.push(p.angle_weight * deg),
                    AngleEncoding::SinCos => {
                        let (s, c) = deg.to_radians().sin_cos();
                        base.push(p.angle_weight * SINCOS_SCALE * s);
                        base.push(p.angle_weight * SINCOS_SCALE * c);
                    }
                }
            }
            if let Some(pos) = &positions {
                base.extend_from_slice(pos.row(f));
            }
        }
        let n_dims = layout.n_dims();
        let root = match (p.root_motion, canonical_root) {
            (false, _) => None,
            (true, Some(track)) => Some(track),
            (true, None) => Some(root_track(clip)?),
        };
        let step = span_frames(clip.frame_time, p.velocity_span);
        let mut out = Vec::with_capacity(clip.frames * n_dims);
        for f in 0..clip.frames {
            out.extend_from_slice(&base[f * base_dims..(f + 1) * base_dims]);
            if p.velocities {
                push_velocity(
                    &mut out,
                    &base,
                    base_dims,
                    f,
                    clip,
                    layout,
                    Difference {
                        step,
                        weight: p.velocity_weight,
                        jump_ratio: p.jump_ratio,
                    },
                );
            }
            if let Some(track) = &root {
                // Measured: the jump rule on this block changed no figure.
                let diff = Difference {
                    step,
                    weight: p.root_motion_weight,
                    jump_ratio: None,
                };
                push_root_motion(&mut out, track, f, clip, diff);
            }
        }
        if let Some(bad) = out.iter().position(|v| !v.is_finite()) {
            return Err(FeatureError::NonFinite {
                frame: bad / n_dims,
            });
        }
        Ok(Rows::new(out, n_dims)?)
    }

    /// `(n_frames, 3 * n_joints)`: joint positions relative to the body
    /// root with its heading removed (`fk::positions_in_root_frame`), over
    /// the skeleton's reach, in "degrees".
    fn positions(&self, clip: &Clip) -> Result<Rows, FeatureError> {
        let sk = &clip.skeleton;
        let cols = 3 * sk.joints.len();
        let scale = self.params.position_weight * SINCOS_SCALE / reach(sk, &body_chain(sk));
        let mut pos = fk::positions_in_root_frame(clip);
        if pos.len() != clip.frames * cols {
            return Err(FeatureError::MotionShape);
        }
        pos.iter_mut().for_each(|v| *v *= scale);
        Ok(Rows::new(pos, cols)?)
    }

    /// `(n_frames, 3 x 21)`: the canonical joints (`rig::map_clip`,
    /// `rig::canonical_positions`: Y-up, in leg lengths) relative to the
    /// pelvis, turned by minus the body's heading ([`body_heading`]), over
    /// [`CANONICAL_REACH`], in "degrees"; and the pelvis' track for root
    /// motion in the same units.
    fn canonical(&self, clip: &Clip) -> Result<(Rows, RootTrack), FeatureError> {
        let mapping = rig::map_clip(clip, self.overrides.as_ref())?;
        let all = rig::canonical_positions(clip, &mapping)?;
        if all.len() != clip.frames * rig::JOINT_COUNT {
            return Err(FeatureError::MotionShape);
        }
        let unit = SINCOS_SCALE / CANONICAL_REACH;
        let scale = self.params.position_weight * unit;
        let pelvis = CanonicalJoint::Pelvis.index();
        let mut pos = Vec::with_capacity(all.len() * 3);
        let mut track = RootTrack {
            position: Vec::with_capacity(clip.frames),
            heading: Vec::with_capacity(clip.frames),
        };
        let mut rebuilt = [[0.0; 3]; rig::JOINT_COUNT];
        let lag = self
            .params
            .trajectory
            .map(|t| span_frames(clip.frame_time, Some(t)));
        let last = clip.frames.saturating_sub(1);
        for (f, pose) in all.chunks_exact(rig::JOINT_COUNT).enumerate() {
            let path = lag.map(|k| {
                let at = |g: usize| all[g * rig::JOINT_COUNT + pelvis];
                [at(f.saturating_sub(k)), at((f + k).min(last))]
            });
            let pose = if self.params.proportions {
                with_canonical_lengths(pose, &mut rebuilt);
                &rebuilt[..]
            } else {
                pose
            };
            let origin = pose[pelvis];
            let h = body_heading(pose);
            let (s, c) = h.sin_cos();
            let room = self.params.origin.then_some([0.0; 3]);
            let joints: &[[f64; 3]] = if self.params.positions { pose } else { &[] };
            for q in joints
                .iter()
                .chain(room.iter().filter(|_| self.params.positions))
                .chain(path.iter().flatten().filter(|_| self.params.positions))
            {
                let d = [q[0] - origin[0], q[1] - origin[1], q[2] - origin[2]];
                // Ry(-heading) * d, as in fk::positions_in_root_frame.
                pos.extend([c * d[0] - s * d[2], d[1], s * d[0] + c * d[2]].map(|v| v * scale));
            }
            if self.params.bones {
                let w = self.params.bone_weight * SINCOS_SCALE;
                for (child, parent) in BONES {
                    let (a, b) = (pose[parent.index()], pose[child.index()]);
                    let d = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
                    let len = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
                    // A stand-in toe at its ankle has no direction.
                    let k = if len > 1e-9 { w / len } else { 0.0 };
                    pos.extend([c * d[0] - s * d[2], d[1], s * d[0] + c * d[2]].map(|v| v * k));
                }
            }
            track.position.push(origin.map(|v| v * unit));
            track.heading.push(h);
        }
        let points = self.params.canonical_points();
        Ok((Rows::new(pos, 3 * points)?, track))
    }
}

/// The canonical body's bones as `(joint, parent)`.
pub const BONES: [(CanonicalJoint, CanonicalJoint); 20] = {
    use CanonicalJoint as C;
    [
        (C::Spine, C::Pelvis),
        (C::Chest, C::Spine),
        (C::Neck, C::Chest),
        (C::Head, C::Neck),
        (C::LeftClavicle, C::Chest),
        (C::LeftUpperArm, C::LeftClavicle),
        (C::LeftForearm, C::LeftUpperArm),
        (C::LeftHand, C::LeftForearm),
        (C::RightClavicle, C::Chest),
        (C::RightUpperArm, C::RightClavicle),
        (C::RightForearm, C::RightUpperArm),
        (C::RightHand, C::RightForearm),
        (C::LeftHip, C::Pelvis),
        (C::LeftKnee, C::LeftHip),
        (C::LeftAnkle, C::LeftKnee),
        (C::LeftToe, C::LeftAnkle),
        (C::RightHip, C::Pelvis),
        (C::RightKnee, C::RightHip),
        (C::RightAnkle, C::RightKnee),
        (C::RightToe, C::RightAnkle),
    ]
};

/// The length of each bone of [`BONES`] (same order) on the Bandai Namco
/// rig, in its leg lengths: the body [`FeatureParams::proportions`] rebuilds
/// every rig's poses on. Checked against the rig in the tests.
#[rustfmt::skip]
pub const CANONICAL_BONE_LENGTHS: [f64; 20] = [
    // Spine, chest, neck, head.
    0.19653, 0.11233, 0.20455, 0.08064,
    // Clavicle, upper arm, forearm, hand (left, then right).
    0.17383, 0.06680, 0.30385, 0.27841, 0.17383, 0.06680, 0.30385, 0.27841,
    // Hip, knee, ankle, toe (left, then right).
    0.08531, 0.48811, 0.51189, 0.14681, 0.08531, 0.48811, 0.51189, 0.14681,
];

/// Where the limbs attach to the torso on the canonical body: the
/// clavicles and upper arms in the chest's frame, the hips in the pelvis'
/// (see [`torso_frames`]), in leg lengths, the Bandai Namco rig's over the
/// frames of its sample clips. Rigs place these joints differently (CMU's
/// shoulders sit twice as wide against its legs as Bandai's): what a motion
/// does is in the limbs, not in where a rig put the shoulder.
#[rustfmt::skip]
pub const CANONICAL_ATTACHMENTS: [[f64; 3]; 6] = [
    // Clavicles and upper arms (left, right) in the chest's frame; the
    // sides' means, mirrored.
    [0.06215, 0.16220, -0.00303], [0.12495, 0.15945, -0.02364],
    [-0.06215, 0.16220, -0.00303], [-0.12495, 0.15945, -0.02364],
    // Hips (left, right) in the pelvis' frame.
    [0.08080, -0.02738, 0.0], [-0.08080, -0.02738, 0.0],
];

/// The joints [`CANONICAL_ATTACHMENTS`] places, in its order.
pub const ATTACHED: [CanonicalJoint; 6] = [
    CanonicalJoint::LeftClavicle,
    CanonicalJoint::LeftUpperArm,
    CanonicalJoint::RightClavicle,
    CanonicalJoint::RightUpperArm,
    CanonicalJoint::LeftHip,
    CanonicalJoint::RightHip,
];

/// The chest's and the pelvis' frames of a canonical pose, as rotations
/// whose columns are (left, up, forward): left from the right upper arm to
/// the left (the right hip to the left for the pelvis), up from the chest
/// to the neck (the pelvis to the spine) made orthogonal to it, forward
/// their cross product. `None` when a line has no length or the two are
/// parallel.
fn torso_frames(pose: &[[f64; 3]]) -> Option<(Matrix3<f64>, Matrix3<f64>)> {
    use CanonicalJoint as C;
    let at = |c: C| Vector3::from(pose[c.index()]);
    let frame = |left: Vector3<f64>, up: Vector3<f64>| {
        let x = left.try_normalize(1e-9)?;
        let y = (up - x * x.dot(&up)).try_normalize(1e-9)?;
        Some(Matrix3::from_columns(&[x, y, x.cross(&y)]))
    };
    let chest = frame(
        at(C::LeftUpperArm) - at(C::RightUpperArm),
        at(C::Neck) - at(C::Chest),
    )?;
    let pelvis = frame(
        at(C::LeftHip) - at(C::RightHip),
        at(C::Spine) - at(C::Pelvis),
    )?;
    Some((chest, pelvis))
}

/// The [`ATTACHED`] joints of `pose` in its own torso frames (what
/// [`CANONICAL_ATTACHMENTS`] holds for the Bandai rig); `None` as
/// [`torso_frames`].
pub fn attachments(pose: &[[f64; 3]]) -> Option<[[f64; 3]; 6]> {
    use CanonicalJoint as C;
    let (chest, pelvis) = torso_frames(pose)?;
    let mut out = [[0.0; 3]; 6];
    for (o, j) in out.iter_mut().zip(ATTACHED) {
        let (frame, from) = match j {
            C::LeftHip | C::RightHip => (&pelvis, C::Pelvis),
            _ => (&chest, C::Chest),
        };
        let d = Vector3::from(pose[j.index()]) - Vector3::from(pose[from.index()]);
        *o = (frame.transpose() * d).into();
    }
    Some(out)
}

/// `pose` rebuilt into `out` on the canonical body's proportions: from the
/// pelvis out, each joint of [`BONES`] (parents come first) at its parent
/// plus the bone's direction in `pose` times its canonical length, except
/// the [`ATTACHED`] joints, which sit at [`CANONICAL_ATTACHMENTS`] in
/// `pose`'s torso frames; a bone of no length in `pose` (a stand-in toe at
/// its ankle) stays of no length. Without torso frames (a degenerate pose)
/// the attached joints follow their bones like the rest.
fn with_canonical_lengths(pose: &[[f64; 3]], out: &mut [[f64; 3]; rig::JOINT_COUNT]) {
    use CanonicalJoint as C;
    let frames = torso_frames(pose);
    let pelvis = C::Pelvis.index();
    out[pelvis] = pose[pelvis];
    for ((child, parent), len) in BONES.iter().zip(CANONICAL_BONE_LENGTHS) {
        if let (Some((chest, hips)), Some(k)) = (&frames, ATTACHED.iter().position(|j| j == child))
        {
            let (frame, from) = match child {
                C::LeftHip | C::RightHip => (hips, C::Pelvis),
                _ => (chest, C::Chest),
            };
            let d = frame * Vector3::from(CANONICAL_ATTACHMENTS[k]);
            let p = out[from.index()];
            out[child.index()] = [p[0] + d[0], p[1] + d[1], p[2] + d[2]];
            continue;
        }
        let (a, b) = (pose[parent.index()], pose[child.index()]);
        let d = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
        let norm = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        let k = if norm > 1e-9 { len / norm } else { 0.0 };
        let p = out[parent.index()];
        out[child.index()] = [p[0] + k * d[0], p[1] + k * d[1], p[2] + k * d[2]];
    }
}

/// The reach (`reach`: the longest bone chain from the body root) of the
/// Bandai Namco rig in its leg lengths (hip to ankle): 98.65 cm over
/// 80.07 cm. Canonical positions are divided by it, so that on that rig
/// they have the magnitudes of the skeleton positions and the weights
/// chosen for those keep their meaning.
pub const CANONICAL_REACH: f64 = 1.232;

/// The heading (radians about +Y, 0 facing +Z) of a canonical pose (Y-up):
/// forward is `left x up` for `left` the line from the right hip to the
/// left hip (the character's left is `up x forward`), taken horizontal.
/// When that line is near vertical (lying on one side), forward is the
/// horizontal part of `left x (chest - pelvis)` instead; 0 when both
/// vanish.
pub fn body_heading(pose: &[[f64; 3]]) -> f64 {
    use CanonicalJoint as C;
    let at = |c: C| pose.get(c.index()).copied().unwrap_or([0.0; 3]);
    let sub = |a: [f64; 3], b: [f64; 3]| [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
    let left = sub(at(C::LeftHip), at(C::RightHip));
    let norm = (left[0] * left[0] + left[1] * left[1] + left[2] * left[2]).sqrt();
    // left x up, up = +Y: (-left.z, 0, left.x).
    let (mut fx, mut fz) = (-left[2], left[0]);
    if (fx * fx + fz * fz).sqrt() < 0.1 * norm {
        let s = sub(at(C::Chest), at(C::Pelvis));
        // The horizontal part of left x s.
        fx = left[1] * s[2] - left[2] * s[1];
        fz = left[0] * s[1] - left[1] * s[0];
    }
    if fx * fx + fz * fz > 0.0 && fx.is_finite() && fz.is_finite() {
        fx.atan2(fz)
    } else {
        0.0
    }
}

/// The body root's path: per frame its world position over the reach, in
/// "degrees" (as the positions block), and its heading in radians.
struct RootTrack {
    /// `(n_frames, 3)`.
    position: Vec<[f64; 3]>,
    heading: Vec<f64>,
}

fn root_track(clip: &Clip) -> Result<RootTrack, FeatureError> {
    let sk = &clip.skeleton;
    let r = fk::body_root(sk);
    let n = sk.joints.len();
    let scale = SINCOS_SCALE / reach(sk, &body_chain(sk));
    let all = fk::all_positions(clip);
    let heading = fk::headings(clip);
    if all.len() != clip.frames * 3 * n || heading.len() != clip.frames {
        return Err(FeatureError::MotionShape);
    }
    let position = all
        .chunks_exact(3 * n)
        .map(|row| [row[3 * r], row[3 * r + 1], row[3 * r + 2]].map(|v| v * scale))
        .collect();
    Ok(RootTrack { position, heading })
}

/// A central difference's frames each side ([`span_frames`]) and the
/// block's weight.
#[derive(Clone, Copy)]
struct Difference {
    step: usize,
    weight: f64,
    /// [`FeatureParams::jump_ratio`], for the velocity block.
    jump_ratio: Option<f64>,
}

/// The default [`FeatureParams::jump_ratio`]. On the sample's synthetic
/// takes (clips joined end to end, so the poses jump at every join) 2, 3
/// and 5 gave the same segment figures (top-hit IoU 0.954 -> 0.959, P@10
/// 0.904 -> 0.913, mAP 0.682 -> 0.710-0.717) and left the clip figures
/// as they were.
pub const JUMP_RATIO: f64 = 3.0;

/// `span` seconds in whole frames (the nearest), at least one; one without
/// a span: the frames each side of a frame that a velocity or a trajectory
/// point reaches.
fn span_frames(frame_time: f64, span: Option<f64>) -> usize {
    let frames = span.map_or(1.0, |s| (s / frame_time).round());
    if frames.is_finite() && frames >= 1.0 {
        (frames as usize).min(1 << 16)
    } else {
        1
    }
}

/// Appends frame `f`'s root-motion block: the central-difference velocity
/// of the body root turned by minus the frame's heading (so it reads
/// lateral, vertical, forward whatever way the actor faces), then the
/// heading rate in degrees per second; zeros for a single frame.
fn push_root_motion(
    out: &mut Vec<f64>,
    track: &RootTrack,
    f: usize,
    clip: &Clip,
    Difference { step, weight, .. }: Difference,
) {
    let lo = f.saturating_sub(step);
    let hi = (f + step).min(clip.frames.saturating_sub(1));
    let (Some(a), Some(b), Some(&ha), Some(&hb), Some(&h)) = (
        track.position.get(lo),
        track.position.get(hi),
        track.heading.get(lo),
        track.heading.get(hi),
        track.heading.get(f),
    ) else {
        return out.extend([0.0; ROOT_MOTION_DIMS]);
    };
    if hi <= lo {
        return out.extend([0.0; ROOT_MOTION_DIMS]);
    }
    let k = weight / ((hi - lo) as f64 * clip.frame_time);
    let d = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
    // Ry(-heading) * d, as in fk::positions_in_root_frame.
    let (s, c) = h.sin_cos();
    out.extend([
        k * (c * d[0] - s * d[2]),
        k * d[1],
        k * (s * d[0] + c * d[2]),
        k * wrap_diff(hb - ha, 2.0 * PI).to_degrees(),
    ]);
}

/// Appends frame `f`'s velocity block: central differences over `step`
/// frames each side inside the clip, shorter at its ends, zero for a single
/// frame; angle differences wrap in Degrees so a step across +-180 is
/// small.
fn push_velocity(
    out: &mut Vec<f64>,
    base: &[f64],
    dims: usize,
    f: usize,
    clip: &Clip,
    layout: &FeatureLayout,
    Difference {
        step,
        weight,
        jump_ratio,
    }: Difference,
) {
    let mut lo = f.saturating_sub(step);
    let mut hi = (f + step).min(clip.frames.saturating_sub(1));
    if hi <= lo {
        out.extend(std::iter::repeat_n(0.0, dims));
        return;
    }
    let row = |g: usize| &base[g * dims..(g + 1) * dims];
    let period = layout.period();
    let diff = |k: usize, x: f64, y: f64| match period {
        Some(p) if k < layout.angle_dims => wrap_diff(x - y, p),
        _ => x - y,
    };
    if let Some(ratio) = jump_ratio
        && lo < f
        && f < hi
    {
        // Squared norms per squared frame of the two one-sided differences,
        // over the angles and positions: a jump is the body's, and the bone
        // directions (the block's last columns) leave the decision, and so
        // the velocities of the other columns, as without them.
        let judged = dims - layout.bone_dims;
        let norm = |a: usize, b: usize| {
            let (x, y) = (row(b), row(a));
            let sum: f64 = (0..judged).map(|k| sq(diff(k, x[k], y[k]))).sum();
            sum / sq((b - a) as f64)
        };
        let (back, ahead) = (norm(lo, f), norm(f, hi));
        let r2 = ratio * ratio;
        if back > r2 * ahead {
            lo = f;
        } else if ahead > r2 * back {
            hi = f;
        }
    }
    let dt = (hi - lo) as f64 * clip.frame_time;
    let (a, b) = (row(lo), row(hi));
    for (k, (x, y)) in b.iter().zip(a).enumerate() {
        out.push(weight * diff(k, *x, *y) / dt);
    }
}

fn sq(x: f64) -> f64 {
    x * x
}

/// `d` reduced to `[-p/2, p/2]`.
fn wrap_diff(d: f64, p: f64) -> f64 {
    d - p * (d / p).round()
}

/// The path from the ROOT down to the body root (`fk::body_root`: the
/// first joint with two or more children), top first.
fn body_chain(sk: &Skeleton) -> Vec<usize> {
    let mut chain = vec![fk::body_root(sk)];
    // Parents precede children, so each step goes to a smaller index.
    while let Some(p) = chain
        .last()
        .and_then(|&j| sk.joints.get(j))
        .and_then(|j| j.parent)
    {
        if chain.len() > sk.joints.len() || chain.last().is_some_and(|&j| p >= j) {
            break;
        }
        chain.push(p);
    }
    chain.reverse();
    chain
}

/// The axes of a joint's rotation channels in file order, when there are
/// exactly three distinct ones.
fn rotation_order(channels: &[Channel]) -> Option<[usize; 3]> {
    let axes: Vec<usize> = channels
        .iter()
        .filter(|c| c.is_rotation())
        .map(|c| c.axis())
        .collect();
    match axes[..] {
        [a, b, c] if a != b && b != c && a != c => Some([a, b, c]),
        _ => None,
    }
}

fn axis_rotation(axis: usize, degrees: f64) -> UnitQuaternion<f64> {
    let ax = match axis {
        0 => Vector3::x_axis(),
        1 => Vector3::y_axis(),
        _ => Vector3::z_axis(),
    };
    UnitQuaternion::from_axis_angle(&ax, degrees.to_radians())
}

/// A joint's local rotation: BVH applies the channels in file order, the
/// first outermost (`Zrotation Xrotation Yrotation` is `Rz * Rx * Ry`).
fn joint_rotation(sk: &Skeleton, joint: usize, frame: &[f32]) -> UnitQuaternion<f64> {
    let j = &sk.joints[joint];
    let mut q = UnitQuaternion::identity();
    for (c, ch) in j.channels.iter().enumerate() {
        if ch.is_rotation() {
            q *= axis_rotation(ch.axis(), f64::from(frame[j.channel_start + c]));
        }
    }
    q
}

/// The world rotation of the last joint of `chain`, a parent-to-child path.
fn chain_rotation(sk: &Skeleton, chain: &[usize], frame: &[f32]) -> UnitQuaternion<f64> {
    chain.iter().fold(UnitQuaternion::identity(), |q, &j| {
        q * joint_rotation(sk, j, frame)
    })
}

/// The skeleton's reach: the longest sum of bone lengths from the body root
/// to an end (joint or End Site). Offsets of the chain above and including
/// the body root are not bones (Bandai's `Hips` OFFSET is a room position).
fn reach(sk: &Skeleton, chain: &[usize]) -> f64 {
    let mut depth = vec![0.0_f64; sk.joints.len()];
    let mut best = 0.0_f64;
    for (i, j) in sk.joints.iter().enumerate() {
        let own = if chain.contains(&i) {
            0.0
        } else {
            Vector3::from(j.offset).norm()
        };
        depth[i] = own + j.parent.filter(|&p| p < i).map_or(0.0, |p| depth[p]);
        let tip = j
            .end_sites
            .iter()
            .map(|e| Vector3::from(*e).norm())
            .fold(0.0, f64::max);
        best = best.max(depth[i] + tip);
    }
    if best > 1e-9 { best } else { 1.0 }
}

/// Splits a world rotation into `(twist, swing)` with `q = twist * swing`,
/// the twist a rotation about the world +Y axis (the heading).
///
/// Why the swing is heading-free: for `r` a rotation about Y by `a`, the
/// `(w, y)` components of `r * q` are those of `q` turned by `a/2` (the
/// cross-product term of the product has no Y component), so the twist of
/// `r * q` is `r * twist` and its swing is unchanged.
pub fn split_heading(q: &UnitQuaternion<f64>) -> (UnitQuaternion<f64>, UnitQuaternion<f64>) {
    let (w, y) = (q.w, q.j);
    let n = (w * w + y * y).sqrt();
    if n < 1e-9 {
        return (UnitQuaternion::identity(), *q);
    }
    let twist = UnitQuaternion::new_unchecked(Quaternion::new(w / n, 0.0, y / n, 0.0));
    (twist, twist.inverse() * q)
}

/// Tait-Bryan angles (radians) `(a, b, c)` with `m = R_i(a) R_j(b) R_k(c)`
/// for the axis order `[i, j, k]` (a permutation of 0, 1, 2). At gimbal
/// lock (`cos b = 0`) the last angle is set to 0.
pub fn euler_from_matrix(m: &Matrix3<f64>, order: [usize; 3]) -> [f64; 3] {
    let [i, j, k] = order;
    // +1 for the cyclic orders XYZ, YZX, ZXY.
    let s = if (j + 3 - i) % 3 == 1 { 1.0 } else { -1.0 };
    let cb = (m[(i, i)] * m[(i, i)] + m[(i, j)] * m[(i, j)]).sqrt();
    let b = (s * m[(i, k)]).atan2(cb);
    if cb < 1e-12 {
        let a = (s * m[(k, j)]).atan2(m[(j, j)]);
        return [a, b, 0.0];
    }
    let a = (-s * m[(j, k)]).atan2(m[(k, k)]);
    let c = (-s * m[(i, j)]).atan2(m[(i, i)]);
    [a, b, c]
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::core::bvh::Joint;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    const ZXY: [Channel; 3] = [Channel::Zrotation, Channel::Xrotation, Channel::Yrotation];
    const POS: [Channel; 3] = [Channel::Xposition, Channel::Yposition, Channel::Zposition];

    fn joint(
        name: &str,
        parent: Option<usize>,
        offset: [f64; 3],
        six: bool,
        start: usize,
    ) -> Joint {
        let channels = if six {
            [POS, ZXY].concat()
        } else {
            ZXY.to_vec()
        };
        Joint {
            name: name.into(),
            parent,
            offset,
            channels,
            channel_start: start,
            end_sites: Vec::new(),
        }
    }

    /// A Bandai-like skeleton: a dummy root, the hips under it, a spine and
    /// two legs; 6 channels per joint.
    pub(crate) fn bandai_like_skeleton() -> Skeleton {
        let mut joints = vec![
            joint("joint_Root", None, [0.0; 3], true, 0),
            joint("Hips", Some(0), [4.0, 90.0, -400.0], true, 6),
            joint("Spine", Some(1), [15.0, 0.0, 0.0], true, 12),
            joint("Head", Some(2), [30.0, 0.0, 0.0], true, 18),
            joint("Leg_L", Some(1), [-2.0, -6.0, 0.0], true, 24),
            joint("Foot_L", Some(4), [40.0, 0.0, 0.0], true, 30),
            joint("Leg_R", Some(1), [-2.0, 6.0, 0.0], true, 36),
            joint("Foot_R", Some(6), [40.0, 0.0, 0.0], true, 42),
        ];
        joints[3].end_sites.push([5.0, 0.0, 0.0]);
        Skeleton {
            joints,
            channel_count: 48,
        }
    }

    /// A random clip of `frames` frames on `sk`: non-root position channels
    /// equal the offsets (as in the Bandai files), angles random.
    pub(crate) fn random_clip(sk: &Skeleton, frames: usize, seed: u64) -> Clip {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut motion = Vec::with_capacity(frames * sk.channel_count);
        for _ in 0..frames {
            for (ji, j) in sk.joints.iter().enumerate() {
                for (c, ch) in j.channels.iter().enumerate() {
                    let v = if ch.is_rotation() {
                        if ji == 0 {
                            0.0
                        } else {
                            rng.gen_range(-170.0..170.0)
                        }
                    } else if ji == 1 {
                        rng.gen_range(-100.0..100.0)
                    } else {
                        j.offset[c % 3]
                    };
                    motion.push(v as f32);
                }
            }
        }
        Clip {
            skeleton: sk.clone(),
            frame_time: 1.0 / 30.0,
            motion,
            frames,
        }
    }

    fn set_rotation(clip: &mut Clip, joint: usize, frame: usize, q: &UnitQuaternion<f64>) {
        let sk = &clip.skeleton;
        let j = &sk.joints[joint];
        let order = rotation_order(&j.channels).unwrap();
        let e = euler_from_matrix(q.to_rotation_matrix().matrix(), order);
        let start = frame * sk.channel_count + j.channel_start;
        let rot: Vec<usize> = (0..j.channels.len())
            .filter(|&c| j.channels[c].is_rotation())
            .collect();
        for (k, c) in rot.into_iter().enumerate() {
            clip.motion[start + c] = e[k].to_degrees() as f32;
        }
    }

    /// Turns the whole clip about the world vertical by `degrees`.
    fn turn_clip(clip: &Clip, degrees: f64) -> Clip {
        let mut out = clip.clone();
        let r = axis_rotation(1, degrees);
        for f in 0..clip.frames {
            let q = joint_rotation(&clip.skeleton, 1, clip.frame(f));
            set_rotation(&mut out, 1, f, &(r * q));
            let s = f * clip.skeleton.channel_count + 6;
            let p = Vector3::new(
                f64::from(clip.motion[s]),
                f64::from(clip.motion[s + 1]),
                f64::from(clip.motion[s + 2]),
            );
            let p = r * p;
            for k in 0..3 {
                out.motion[s + k] = p[k] as f32;
            }
        }
        out
    }

    fn max_abs_diff(a: &Rows, b: &Rows) -> f64 {
        a.as_slice()
            .iter()
            .zip(b.as_slice())
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn euler_decomposition_round_trips_for_all_six_orders() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let orders = [
            [0, 1, 2],
            [0, 2, 1],
            [1, 0, 2],
            [1, 2, 0],
            [2, 0, 1],
            [2, 1, 0],
        ];
        for order in orders {
            for t in 0..200 {
                let mut ang: [f64; 3] = [0.0; 3];
                for a in &mut ang {
                    *a = rng.gen_range(-179.0..179.0);
                }
                if t == 0 {
                    ang[1] = 90.0; // gimbal lock
                }
                let q = axis_rotation(order[0], ang[0])
                    * axis_rotation(order[1], ang[1])
                    * axis_rotation(order[2], ang[2]);
                let e = euler_from_matrix(q.to_rotation_matrix().matrix(), order);
                let back = axis_rotation(order[0], e[0].to_degrees())
                    * axis_rotation(order[1], e[1].to_degrees())
                    * axis_rotation(order[2], e[2].to_degrees());
                assert!(q.angle_to(&back) < 1e-6, "order {order:?} angles {ang:?}");
            }
        }
    }

    #[test]
    fn the_pose_matrix_has_one_row_per_frame_and_the_layouts_width() {
        let sk = bandai_like_skeleton();
        let clip = random_clip(&sk, 7, 3);
        let n_rot = 8 * 3;
        let cases = [
            (
                FeatureParams {
                    drop_heading: false,
                    ..FeatureParams::paper()
                },
                n_rot,
            ),
            (
                FeatureParams {
                    encoding: AngleEncoding::SinCos,
                    ..FeatureParams::paper()
                },
                2 * n_rot,
            ),
            // The dummy root and the hips fold into one swing: 3 angles fewer.
            (
                FeatureParams {
                    drop_heading: true,
                    positions: false,
                    ..FeatureParams::default()
                },
                2 * (n_rot - 3),
            ),
            (
                FeatureParams {
                    positions: true,
                    velocities: true,
                    ..FeatureParams::default()
                },
                2 * (2 * (n_rot - 3) + 3 * 8),
            ),
        ];
        for (params, dims) in cases {
            let rows = params.check().unwrap().extract(&clip).unwrap();
            assert_eq!((rows.rows(), rows.cols()), (7, dims), "{params:?}");
        }
    }

    #[test]
    fn sincos_distance_matches_the_wrapped_degrees_distance_for_small_angles() {
        let sk = bandai_like_skeleton();
        let a = random_clip(&sk, 1, 5);
        let mut b = a.clone();
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        for j in &sk.joints {
            for (c, ch) in j.channels.iter().enumerate() {
                if ch.is_rotation() {
                    b.motion[j.channel_start + c] += rng.gen_range(-0.5..0.5);
                }
            }
        }
        // One angle across the +-180 seam: 179.8 against -179.9 is 0.3 apart.
        let seam = sk.joints[2].channel_start + 3;
        b.motion[seam] = 179.8;
        let mut a = a;
        a.motion[seam] = -179.9;
        let deg = FeatureParams {
            drop_heading: false,
            ..FeatureParams::paper()
        }
        .check()
        .unwrap();
        let sc = FeatureParams {
            encoding: AngleEncoding::SinCos,
            ..deg.params().clone()
        }
        .check()
        .unwrap();
        let ld = deg.layout(&sk).unwrap();
        let ls = sc.layout(&sk).unwrap();
        let dd = ld.sq_distance(
            deg.extract(&a).unwrap().row(0),
            deg.extract(&b).unwrap().row(0),
        );
        let ds = ls.sq_distance(
            sc.extract(&a).unwrap().row(0),
            sc.extract(&b).unwrap().row(0),
        );
        assert!(dd > 0.5, "the perturbation is not tiny: {dd}");
        assert!((dd - ds).abs() / dd < 1e-4, "wrapped {dd} vs sincos {ds}");
    }

    #[test]
    fn turning_a_clip_about_the_vertical_leaves_heading_free_features_unchanged() {
        let sk = bandai_like_skeleton();
        let clip = random_clip(&sk, 12, 9);
        for encoding in [AngleEncoding::Degrees, AngleEncoding::SinCos] {
            let params = FeatureParams {
                encoding,
                drop_heading: true,
                positions: true,
                velocities: true,
                root_motion: true,
                ..FeatureParams::default()
            }
            .check()
            .unwrap();
            let base = params.extract(&clip).unwrap();
            let layout = params.layout(&sk).unwrap();
            for turn in [37.0, -120.0, 180.0] {
                let turned = params.extract(&turn_clip(&clip, turn)).unwrap();
                for f in 0..clip.frames {
                    let d = layout.sq_distance(base.row(f), turned.row(f));
                    assert!(d < 1e-4, "{encoding:?} turn {turn} frame {f}: {d}");
                }
            }
            // Keeping the heading, the same turn does change the features.
            let keep = FeatureParams {
                drop_heading: false,
                ..params.params().clone()
            }
            .check()
            .unwrap();
            let d = max_abs_diff(
                &keep.extract(&clip).unwrap(),
                &keep.extract(&turn_clip(&clip, 37.0)).unwrap(),
            );
            assert!(d > 1.0);
        }
    }

    #[test]
    fn velocities_of_a_static_clip_are_zero() {
        let sk = bandai_like_skeleton();
        let one = random_clip(&sk, 1, 11);
        let mut clip = one.clone();
        clip.frames = 5;
        clip.motion = one.motion.repeat(5);
        for encoding in [AngleEncoding::Degrees, AngleEncoding::SinCos] {
            let params = FeatureParams {
                encoding,
                positions: true,
                velocities: true,
                ..FeatureParams::default()
            };
            let checked = params.check().unwrap();
            let layout = checked.layout(&sk).unwrap();
            let rows = checked.extract(&clip).unwrap();
            let start = layout.angle_dims() + layout.position_dims();
            for r in rows.iter() {
                assert!(r[start..].iter().all(|v| v.abs() < 1e-9));
            }
            assert_eq!(checked.extract(&one).unwrap().rows(), 1);
        }
    }

    #[test]
    fn velocities_are_per_second_so_frame_rates_compare() {
        let sk = bandai_like_skeleton();
        let mut slow = random_clip(&sk, 3, 12);
        let c = sk.joints[2].channel_start + 3;
        for f in 0..3 {
            slow.motion[f * sk.channel_count + c] = 10.0 * f as f32;
        }
        let mut fast = slow.clone();
        fast.frame_time /= 2.0;
        for f in 0..3 {
            fast.motion[f * sk.channel_count + c] = 5.0 * f as f32;
        }
        let params = FeatureParams {
            velocities: true,
            drop_heading: false,
            ..FeatureParams::paper()
        };
        let checked = params.check().unwrap();
        let a = checked.extract(&slow).unwrap();
        let b = checked.extract(&fast).unwrap();
        let layout = checked.layout(&sk).unwrap();
        // The velocity block starts after the angles; that channel is angle 6.
        let k = layout.angle_dims() + 6;
        assert!((a.row(1)[k] - 0.1 * 300.0).abs() < 1e-3);
        assert!((a.row(1)[k] - b.row(1)[k]).abs() < 1e-3);
    }

    #[test]
    fn a_jump_in_the_poses_gives_its_frames_the_velocity_of_the_smooth_side() {
        let sk = bandai_like_skeleton();
        let mut clip = random_clip(&sk, 10, 12);
        clip.motion.fill(0.0);
        let c = sk.joints[2].channel_start + 3;
        // One degree a frame, with a jump of 90 degrees between frames 4 and 5.
        for f in 0..10 {
            let jump = if f >= 5 { 90.0 } else { 0.0 };
            clip.motion[f * sk.channel_count + c] = f as f32 + jump;
        }
        let velocity = |jump_ratio: Option<f64>| {
            let checked = FeatureParams {
                velocities: true,
                drop_heading: false,
                jump_ratio,
                ..FeatureParams::paper()
            }
            .check()
            .unwrap();
            let k = checked.layout(&sk).unwrap().angle_dims() + 6;
            let f = checked.extract(&clip).unwrap();
            (0..10).map(|g| f.row(g)[k]).collect::<Vec<_>>()
        };
        // Weight 0.1 times degrees per second.
        let per_frame = |d: f64| 0.1 * d / clip.frame_time;
        let limited = velocity(Some(JUMP_RATIO));
        for g in 1..9 {
            assert!(
                (limited[g] - per_frame(1.0)).abs() < 1e-9,
                "frame {g}: {limited:?}"
            );
        }
        let central = velocity(None);
        assert!((central[4] - per_frame(46.0)).abs() < 1e-9, "{central:?}");
        assert!((central[5] - per_frame(46.0)).abs() < 1e-9, "{central:?}");
        assert!((central[2] - limited[2]).abs() < 1e-12);
        for bad in [1.0, 0.5, f64::NAN] {
            let e = FeatureParams {
                jump_ratio: Some(bad),
                ..FeatureParams::canonical()
            }
            .check()
            .unwrap_err();
            assert!(e.to_string().contains("jump_ratio"), "{e}");
        }
    }

    #[test]
    fn root_motion_reads_forward_speed_and_turning_rate_in_the_body_frame() {
        let sk = bandai_like_skeleton();
        let frames = 6;
        let mut clip = random_clip(&sk, frames, 13);
        let params = FeatureParams {
            root_motion: true,
            root_motion_weight: 0.5,
            ..FeatureParams::default()
        }
        .check()
        .unwrap();
        let layout = params.layout(&sk).unwrap();
        let start = layout.n_dims() - 4;
        assert_eq!(
            (layout.root_motion_dims(), start),
            (4, layout.angle_dims() + layout.position_dims())
        );
        // Facing 30 degrees and turning 2 degrees a frame (60 / s), moving
        // 150 cm/s along the facing direction (sin h, 0, cos h).
        // Each step goes along the heading halfway between its frames, so
        // the central difference at frame f is speed * cos(1 degree) along
        // frame f's heading, with no lateral part.
        let speed = 150.0;
        let mut p = [0.0, 90.0, -400.0];
        for f in 0..frames {
            let h = (30.0 + 2.0 * f as f64).to_radians();
            set_rotation(&mut clip, 1, f, &axis_rotation(1, h.to_degrees()));
            let s = f * sk.channel_count + 6;
            for (slot, v) in clip.motion[s..s + 3].iter_mut().zip(p) {
                *slot = v as f32;
            }
            let mid = h + 1.0_f64.to_radians();
            p[0] += speed * clip.frame_time * mid.sin();
            p[2] += speed * clip.frame_time * mid.cos();
        }
        let rows = params.extract(&clip).unwrap();
        let scale = 0.5 * SINCOS_SCALE / reach(&sk, &body_chain(&sk));
        for f in 1..frames - 1 {
            let r = &rows.row(f)[start..];
            let forward = scale * speed * 1.0_f64.to_radians().cos();
            // f32 positions in the file: relative error about 1e-5.
            assert!((r[2] - forward).abs() < 1e-3 * forward, "{f}: {r:?}");
            assert!(
                r[0].abs() < 1e-3 * forward && r[1].abs() < 1e-6,
                "{f}: {r:?}"
            );
            assert!((r[3] - 0.5 * 60.0).abs() < 1e-3, "{f}: {r:?}");
        }
    }

    #[test]
    fn positions_alone_give_three_dimensions_per_joint_and_their_velocities() {
        let sk = bandai_like_skeleton();
        let clip = random_clip(&sk, 5, 14);
        let params = FeatureParams {
            angles: false,
            angle_weight: 0.0,
            velocities: true,
            ..FeatureParams::default()
        }
        .check()
        .unwrap();
        let layout = params.layout(&sk).unwrap();
        assert_eq!(
            (
                layout.angle_dims(),
                layout.position_dims(),
                layout.velocity_dims()
            ),
            (0, 3 * 8, 3 * 8)
        );
        let rows = params.extract(&clip).unwrap();
        let with_angles = FeatureParams {
            velocities: true,
            ..FeatureParams::default()
        }
        .check()
        .unwrap()
        .extract(&clip)
        .unwrap();
        // The same positions as the default features' position block.
        let a = with_angles.cols() / 2 - 24;
        for f in 0..5 {
            assert_eq!(&rows.row(f)[..24], &with_angles.row(f)[a..a + 24]);
        }
        let rerank = FeatureParams::reranking()
            .check()
            .unwrap()
            .layout(&sk)
            .unwrap();
        assert_eq!((rerank.angle_dims(), rerank.n_dims()), (0, layout.n_dims()));
        let json = serde_json::to_string(&FeatureParams::reranking()).unwrap();
        let back: FeatureParams = serde_json::from_str(&json).unwrap();
        assert_eq!(back, FeatureParams::reranking());
        // Settings recorded before the option existed read as angles on.
        let old: FeatureParams = serde_json::from_str("{\"positions\": false}").unwrap();
        assert!(old.angles && !old.root_motion);
        let none = FeatureParams {
            angles: false,
            positions: false,
            ..FeatureParams::default()
        };
        assert_eq!(
            none.check().unwrap().layout(&sk),
            Err(FeatureError::NoDimensions)
        );
    }

    #[test]
    fn a_nonpositive_weight_is_rejected_by_check() {
        let p = FeatureParams {
            angle_weight: 0.0,
            ..FeatureParams::default()
        };
        assert!(matches!(p.check(), Err(FeatureError::InvalidWeight { .. })));
        let p = FeatureParams {
            velocities: true,
            velocity_weight: f64::NAN,
            ..FeatureParams::default()
        };
        assert!(p.check().is_err());
        let json = serde_json::to_string(&FeatureParams::default()).unwrap();
        let back: FeatureParams = serde_json::from_str(&json).unwrap();
        assert_eq!(back, FeatureParams::default());
    }
}
