//! INDI, the device bus of observatories (XML over TCP through
//! `indiserver`): the protocol's messages, a client that keeps the
//! properties of the devices it watches, and a camera source on it.

pub mod camera;
pub mod client;
pub mod xml;
