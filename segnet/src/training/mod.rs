//! The pieces of detector training that need no gradients, as torchvision defines them: matching anchors and
//! proposals to ground truth ([`targets::match_boxes`]), balanced sampling ([`targets::sample_balanced`]), box
//! regression targets ([`crate::boxes::BoxCoder::encode`]) and mask targets ([`targets::mask_target`]). The losses
//! and the optimisation loop build on them.

pub mod targets;
