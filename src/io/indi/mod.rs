//! INDI, the device bus of observatories (XML over TCP through
//! `indiserver`): the protocol's messages, and a client that keeps the
//! properties of the devices it watches.

pub mod driver;
pub mod xml;
