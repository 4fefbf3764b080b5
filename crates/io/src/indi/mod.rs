//! INDI, the device bus of observatories (XML over TCP through
//! `indiserver`): the protocol's messages, a client that keeps the
//! properties of the devices it watches, a camera source on it, and the
//! simulator as a driver.

pub mod camera;
pub mod client;
pub mod xml;
