//! The terminal ground station, in the Elm architecture: a [`model::Model`], a
//! [`message::Message`] enum, `update(&mut Model, Message) -> Vec<Effect>`, and
//! `view(&Model, &mut Frame)`; `runtime` executes the effects and `terminal` sets the
//! terminal up.

pub mod battery;
pub mod edit;
pub mod fence_view;
pub mod manual;
pub mod message;
pub mod model;
pub mod runtime;
pub mod setup;
pub mod terminal;
pub mod update;
pub mod view;

#[cfg(test)]
mod tests;

pub use message::{Effect, FilePurpose, Message};
pub use model::Model;
pub use update::update;
pub use view::view;
