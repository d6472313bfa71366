//! One module per subcommand.

pub mod cloud;
pub mod convert;
pub mod demo;
pub mod fixtures;
pub mod info;
