"""The Rao-Blackwellized particle filter of PoseRBPF: state, motion priors, observation likelihoods,
resampling, estimation, the filter and PoseRBPF++ pose sources."""

from rbpf.filter.estimate import Estimate, mean_translation, rotation_estimate, rotation_summary, summary_entropy
from rbpf.filter.motion import (BlurOperators, constant_velocity_prior, gaussian_taps, rotation_blur_operators,
                                rotation_prior_blur)
from rbpf.filter.observation import (FusedEncoder, MeshDepthRenderer, crop_rois, depth_likelihood,
                                     free_space_violation, gaussian_likelihood_, image_tensor, roi_affine,
                                     rotation_likelihood, rotation_posterior, translation_likelihood)
from rbpf.filter.rbpf import VARIANTS, FilterConfig, PoseRBPF
from rbpf.filter.resample import effective_sample_size, stratified_resample, systematic_resample
from rbpf.filter.sources import NoisyGroundTruthSource, PoseSource, SingleFrameSource, box_roi, box_translation
from rbpf.filter.state import ParticleState

__all__ = [
    "Estimate", "mean_translation", "rotation_estimate", "rotation_summary", "summary_entropy",
    "BlurOperators", "constant_velocity_prior", "gaussian_taps", "rotation_blur_operators", "rotation_prior_blur",
    "FusedEncoder", "MeshDepthRenderer", "crop_rois", "depth_likelihood", "free_space_violation",
    "gaussian_likelihood_", "image_tensor",
    "roi_affine", "rotation_likelihood",
    "rotation_posterior", "translation_likelihood",
    "VARIANTS", "FilterConfig", "PoseRBPF",
    "effective_sample_size", "stratified_resample", "systematic_resample",
    "NoisyGroundTruthSource", "PoseSource", "SingleFrameSource", "box_roi", "box_translation",
    "ParticleState",
]
