//! Hyper-parameters of GuidanceNet and the conventions that turn a query into its inputs.
//!
//! Both structs are serialised into every `model.json`, so that whoever loads a model
//! (the service, an evaluation tool) rebuilds the inputs exactly as they were during training.

use serde::{Deserialize, Serialize};

/// Which network reads the map.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Arch {
    /// The paper's (SPEC §8): a CNN turns the egocentric image into f, which enters every
    /// LSTM step. The image is rendered per query, so the CNN runs per query.
    #[default]
    Paper,
    /// Map-prepared: no image and no CNN. Step t reads the free-orientation masks of the map
    /// prepared at load ([`crate::features::StepMasks`]) at p_h(t), turned into a θ0-relative
    /// profile of `orientation_bins` bins per plane ([`crate::features::orientation_profile`]),
    /// so that a query costs a few cell reads and the LSTM.
    Cspace,
}

impl Arch {
    /// The name used on command lines and in model cards.
    pub fn name(self) -> &'static str {
        match self {
            Arch::Paper => "paper",
            Arch::Cspace => "cspace",
        }
    }
}

/// Architecture of GuidanceNet (SPEC §8). `Default` is the paper's network.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GuidanceNetConfig {
    /// Which network reads the map; the CNN fields below are unused by [`Arch::Cspace`].
    #[serde(default)]
    pub arch: Arch,
    /// Side of the square input image, in pixels.
    pub image_side: usize,
    /// Filters of the first 3×3 convolution.
    pub conv1_filters: usize,
    /// Filters of the second 3×3 convolution.
    pub conv2_filters: usize,
    /// Kernel side of both convolutions (stride 1, no padding).
    pub kernel: usize,
    /// Side (and stride) of the one max-pool layer.
    pub pool: usize,
    /// Hidden size of each direction of the bidirectional LSTM.
    pub lstm_hidden: usize,
    /// Largest number of path vertices a query may have (SPEC §5: 64 points).
    pub max_steps: usize,
    /// [`Arch::Cspace`]: bins of the θ0-relative orientation profile per mask plane (divides
    /// [`MASK_BINS`], at least 4); 0 for the paper's network.
    #[serde(default)]
    pub orientation_bins: usize,
    /// The head's output per step: 0 regresses (cos, sin) of θ(t) − θ0 (the paper's); K ≥ 4
    /// scores K bins of θ(t) − θ0 (bin j centred at j·2π/K), trained with cross-entropy
    /// against a von Mises spread of the label, and decodes the best bin. Where two ways
    /// round an obstacle are both likely, a regression averages them into the obstacle
    /// and a scored bin picks one.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub output_bins: usize,
}

fn is_zero(v: &usize) -> bool {
    *v == 0
}

impl Default for GuidanceNetConfig {
    fn default() -> Self {
        Self {
            arch: Arch::Paper,
            image_side: 30,
            conv1_filters: 32,
            conv2_filters: 64,
            kernel: 3,
            pool: 4,
            lstm_hidden: 64,
            max_steps: 64,
            orientation_bins: 0,
            output_bins: 0,
        }
    }
}

/// Largest value of any size in a [`GuidanceNetConfig`]. A `model.json` is input: with every
/// size bounded, the shapes derived from it cannot overflow (`feature_len` ≤ 2^36).
pub const MAX_SIZE: usize = 4096;

/// Per-step inputs every network has: θ0 encoding (2) and the position (2).
pub const STEP_INPUTS: usize = 4;
/// Orientation bins of a prepared map's cell masks (bit b: the bin centred at −π + (b + ½)·2π/256).
pub const MASK_BINS: usize = 256;
/// Mask planes per step (see [`crate::features::StepMasks`]).
pub const MASK_PLANES: usize = 3;
/// Outputs per step of a regressing head: (cos, sin) of θ(t) − θ0.
pub const STEP_OUTPUTS: usize = 2;

/// Why a [`GuidanceNetConfig`] cannot describe a network.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConfigError {
    /// A size that must be positive is zero.
    #[error("network config: `{0}` must be > 0")]
    Zero(&'static str),
    /// A size is larger than any network this crate builds ([`MAX_SIZE`]).
    #[error("network config: `{name}` = {value} is larger than the {MAX_SIZE} this crate supports")]
    TooLarge {
        /// The field.
        name: &'static str,
        /// Its value.
        value: usize,
    },
    /// The image is too small for two convolutions and one pooling window.
    #[error(
        "network config: image_side {side} is too small for two {kernel}×{kernel} convolutions and a {pool}×{pool} pool"
    )]
    ImageTooSmall {
        /// Configured image side.
        side: usize,
        /// Configured kernel.
        kernel: usize,
        /// Configured pool.
        pool: usize,
    },
    /// A binned head needs at least 4 bins.
    #[error("network config: output_bins {0} must be 0 (regression) or between 4 and {MAX_SIZE}")]
    OutputBins(usize),
    /// The orientation profile's bins do not fit the arch.
    #[error(
        "network config: orientation_bins {0} must divide {MASK_BINS} and be at least 4 for `cspace`, and 0 for `paper`"
    )]
    OrientationBins(usize),
}

impl GuidanceNetConfig {
    /// The map-prepared network: 16 bins (22.5°) per plane, 16 hidden units per direction.
    /// Sized for the 50 µs inference budget on a 2-core VM (batch-1 prediction, T = 7,
    /// measured after 8 epochs on the same 1 163 samples: H 16 / 16 bins 28 µs, 19.2°
    /// validation error; H 32 / 8 bins 43 µs, 18.0°; H 32 / 16 bins 67 µs, 16.9°; H 64 /
    /// 32 bins ~250 µs).
    ///
    /// Its head scores 64 bins of the turn (5.6°): on the leave-one-building-out folds the
    /// predicted sequence alone is valid for 89 instead of 75 of Intel lab's 127 feasible
    /// deviations (README, table 1).
    pub fn cspace() -> Self {
        Self { arch: Arch::Cspace, orientation_bins: 16, lstm_hidden: 16, output_bins: 64, ..Self::default() }
    }

    /// The default network of `arch`.
    pub fn for_arch(arch: Arch) -> Self {
        match arch {
            Arch::Paper => Self::default(),
            Arch::Cspace => Self::cspace(),
        }
    }

    /// Checks that every size is usable; call before building or loading a network.
    pub fn validate(&self) -> Result<(), ConfigError> {
        for (name, v) in [
            ("image_side", self.image_side),
            ("conv1_filters", self.conv1_filters),
            ("conv2_filters", self.conv2_filters),
            ("kernel", self.kernel),
            ("pool", self.pool),
            ("lstm_hidden", self.lstm_hidden),
            ("max_steps", self.max_steps),
        ] {
            if v == 0 {
                return Err(ConfigError::Zero(name));
            }
            if v > MAX_SIZE {
                return Err(ConfigError::TooLarge { name, value: v });
            }
        }
        let shrink = 2 * (self.kernel - 1);
        if self.image_side < shrink + self.pool {
            return Err(ConfigError::ImageTooSmall { side: self.image_side, kernel: self.kernel, pool: self.pool });
        }
        let bins = self.orientation_bins;
        let bins_ok = match self.arch {
            Arch::Paper => bins == 0,
            Arch::Cspace => bins >= 4 && MASK_BINS.is_multiple_of(bins),
        };
        if !bins_ok {
            return Err(ConfigError::OrientationBins(bins));
        }
        if (1..4).contains(&self.output_bins) || self.output_bins > MAX_SIZE {
            return Err(ConfigError::OutputBins(self.output_bins));
        }
        Ok(())
    }

    /// Side of conv2's output over the full image (30 → 26 for the paper).
    pub fn conv2_full_side(&self) -> usize {
        self.image_side + 2 - 2 * self.kernel
    }

    /// Side of the pooled feature map (26 → 6 for the paper).
    pub fn pooled_side(&self) -> usize {
        self.conv2_full_side() / self.pool
    }

    /// Side of the conv2 output region that the pool covers (24 for the paper).
    ///
    /// The pool windows tile a centred square of conv2's output; the remainder
    /// (2 for the paper) is split evenly between both sides. This is equivalent to
    /// cropping the *image* to [`Self::crop_side`] at [`Self::crop_offset`] first, which
    /// is what both the training graph and the fast path do: no work is spent on
    /// pixels that cannot reach the features.
    pub fn pooled_region_side(&self) -> usize {
        self.pooled_side() * self.pool
    }

    /// Offset of the effective image crop (1 for the paper: rows/cols 1..29 of 30).
    pub fn crop_offset(&self) -> usize {
        (self.conv2_full_side() - self.pooled_region_side()) / 2
    }

    /// Side of the effective image crop (28 for the paper).
    pub fn crop_side(&self) -> usize {
        self.pooled_region_side() + 2 * (self.kernel - 1)
    }

    /// Side of conv1's output over the crop (26 for the paper).
    pub fn conv1_side(&self) -> usize {
        self.crop_side() + 1 - self.kernel
    }

    /// Length of the image feature vector f (64·6·6 = 2304 for the paper; 0 without a CNN).
    pub fn feature_len(&self) -> usize {
        match self.arch {
            Arch::Paper => self.conv2_filters * self.pooled_side() * self.pooled_side(),
            Arch::Cspace => 0,
        }
    }

    /// Length of the per-step orientation profile (0 for the paper).
    pub fn profile_len(&self) -> usize {
        match self.arch {
            Arch::Paper => 0,
            Arch::Cspace => MASK_PLANES * self.orientation_bins,
        }
    }

    /// Inputs that change with the step: θ0 encoding, p_h(t) and the profile.
    pub fn step_input_len(&self) -> usize {
        STEP_INPUTS + self.profile_len()
    }

    /// Width of the LSTM input z_t = [f, θ0 encoding, p_h(t), profile] (2308 for the paper).
    pub fn lstm_input_len(&self) -> usize {
        self.feature_len() + self.step_input_len()
    }

    /// Outputs of the head per step: [`STEP_OUTPUTS`], or the bins' scores.
    pub fn step_outputs(&self) -> usize {
        if self.output_bins == 0 { STEP_OUTPUTS } else { self.output_bins }
    }

    /// Whether the network reads an image through the CNN.
    pub fn has_cnn(&self) -> bool {
        self.arch == Arch::Paper
    }

    /// Whether conv2 runs as Winograd F(2×2, 3×3) (3×3 kernel, even output side), else
    /// as im2col + gemm. Both compute the same function.
    pub fn uses_winograd(&self) -> bool {
        self.kernel == 3 && self.pooled_region_side().is_multiple_of(2)
    }

    /// Number of pixels of one input image.
    pub fn image_len(&self) -> usize {
        self.image_side * self.image_side
    }
}

/// Frame in which the image and the positions are expressed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Frame {
    /// Origin at the human's start p_h(0); +x along θ0 (towards the robot), +y to its left.
    Egocentric,
}

/// How the per-step θ0 input is filled.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Theta0Input {
    /// (cos, sin) of θ0 in the egocentric frame, i.e. always (1, 0): the frame is already
    /// rotated by θ0, so the world heading carries no information about the geometry,
    /// and leaving it out keeps the network rotation-invariant (unseen maps may be
    /// oriented differently). The slot stays so that z_t has the paper's shape.
    Egocentric,
    /// (cos θ0, sin θ0) of the world-frame θ0.
    World,
}

/// Encoding of the orientation targets and outputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AngleEncoding {
    /// (cos, sin) of θ(t) − θ0. Raw angles stall on the ±π wrap-around; this does not.
    CosSinRelative,
}

/// How a world-frame query becomes network inputs. Stored in `model.json` and in the
/// dataset manifest; the service must build its inputs with exactly these values.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InputConventions {
    /// Side of the image in pixels (must equal [`GuidanceNetConfig::image_side`]).
    pub image_side_px: usize,
    /// Size of one pixel in metres. 0.5 m/px × 30 px covers 15 × 15 m around the human —
    /// the whole reach of a 6 m deviation with a 2.2 m pivot — at twice the paper's
    /// resolution (1 m/px, the 30 × 30 m crop), which learned faster: 22.5° vs 24.7° mean
    /// validation error after 2 epochs on the same generated buildings.
    pub pixel_size_m: f64,
    /// Each pixel is the blocked fraction of `supersample × supersample` point samples
    /// spread evenly over the pixel, so that walls thinner than a pixel still show.
    pub supersample: usize,
    /// Frame of the image and of the positions.
    pub frame: Frame,
    /// Positions (in the frame, metres) are divided by this before entering the network,
    /// so that they are O(1) beside the CNN features.
    pub position_scale_m: f64,
    /// What the θ0 slot of z_t holds.
    pub theta0_input: Theta0Input,
    /// Encoding of the orientation outputs.
    pub angle_encoding: AngleEncoding,
    /// The network is asked about the human path with points added so that no piece is
    /// longer than this (m), and predicts θ at each of them (the planner interpolates
    /// between); `None`: at the request's own vertices, as the paper does.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub vertex_spacing_m: Option<f64>,
}

impl Default for InputConventions {
    fn default() -> Self {
        Self {
            image_side_px: 30,
            pixel_size_m: 0.5,
            supersample: 4,
            frame: Frame::Egocentric,
            position_scale_m: 5.0,
            theta0_input: Theta0Input::Egocentric,
            angle_encoding: AngleEncoding::CosSinRelative,
            vertex_spacing_m: None,
        }
    }
}

/// Why a set of [`InputConventions`] is unusable.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConventionsError {
    /// A length or scale is zero, negative or not finite.
    #[error("input conventions: `{name}` must be finite and > 0 (got {value})")]
    NotPositive {
        /// Field name.
        name: &'static str,
        /// Offending value.
        value: f64,
    },
    /// The image side disagrees with the network's.
    #[error("input conventions: image_side_px {conventions} differs from the network's image_side {network}")]
    SideMismatch {
        /// Side in the conventions.
        conventions: usize,
        /// Side in the network config.
        network: usize,
    },
}

impl InputConventions {
    /// Checks the values, and that they fit `net`.
    pub fn validate(&self, net: &GuidanceNetConfig) -> Result<(), ConventionsError> {
        for (name, value) in [
            ("image_side_px", self.image_side_px as f64),
            ("pixel_size_m", self.pixel_size_m),
            ("supersample", self.supersample as f64),
            ("position_scale_m", self.position_scale_m),
            ("vertex_spacing_m", self.vertex_spacing_m.unwrap_or(1.0)),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(ConventionsError::NotPositive { name, value });
            }
        }
        if self.image_side_px != net.image_side {
            return Err(ConventionsError::SideMismatch { conventions: self.image_side_px, network: net.image_side });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_shapes() {
        let c = GuidanceNetConfig::default();
        c.validate().unwrap();
        assert_eq!(c.conv2_full_side(), 26);
        assert_eq!(c.pooled_side(), 6);
        assert_eq!(c.crop_offset(), 1);
        assert_eq!(c.crop_side(), 28);
        assert_eq!(c.conv1_side(), 26);
        assert_eq!(c.feature_len(), 2304);
        InputConventions::default().validate(&c).unwrap();
    }

    /// Regression: a `model.json` with `kernel` = u64::MAX made `validate` panic ("attempt
    /// to multiply with overflow"); found by `models/tests/fuzz.rs`.
    #[test]
    fn huge_sizes_are_refused_not_overflowed() {
        for c in [
            GuidanceNetConfig { kernel: usize::MAX, ..Default::default() },
            GuidanceNetConfig { image_side: usize::MAX, ..Default::default() },
            GuidanceNetConfig { pool: usize::MAX, ..Default::default() },
            GuidanceNetConfig { conv2_filters: 1 << 40, ..Default::default() },
        ] {
            assert!(matches!(c.validate(), Err(ConfigError::TooLarge { .. })), "{c:?}");
        }
    }

    #[test]
    fn cspace_shapes() {
        let c = GuidanceNetConfig::cspace();
        c.validate().unwrap();
        assert_eq!(c.feature_len(), 0);
        assert_eq!(c.lstm_input_len(), 4 + 3 * 16);
        for bins in [0, 3, 12, 512] {
            let bad = GuidanceNetConfig { orientation_bins: bins, ..GuidanceNetConfig::cspace() };
            assert_eq!(bad.validate(), Err(ConfigError::OrientationBins(bins)));
        }
        let paper_with_bins = GuidanceNetConfig { orientation_bins: 32, ..Default::default() };
        assert!(paper_with_bins.validate().is_err());
        assert_eq!(c.step_outputs(), 64);
        assert_eq!(GuidanceNetConfig::default().step_outputs(), STEP_OUTPUTS);
        for bins in [1, 3, MAX_SIZE + 1] {
            let bad = GuidanceNetConfig { output_bins: bins, ..GuidanceNetConfig::cspace() };
            assert_eq!(bad.validate(), Err(ConfigError::OutputBins(bins)));
        }
    }

    #[test]
    fn rejects_tiny_image() {
        let c = GuidanceNetConfig { image_side: 7, ..Default::default() };
        assert!(matches!(c.validate(), Err(ConfigError::ImageTooSmall { .. })));
    }
}
