//! The terminal operator interface: the image widget and the
//! pieces it is made of.
//!
//! - [`stretch`]: ADU → display levels (linear/log/asinh/sqrt; min/max,
//!   percentile, zscale limits).
//! - [`colormap`]: levels → colours (grey, viridis, inferno; xterm-256).
//! - [`overlay`]: marks in image coordinates (candidates, references,
//!   centroid, fiber, companion, selection).
//! - [`image_view`]: the widget (half-block and braille) and its viewport.
//! - [`theme`]: TOML themes with a palette and semantic slots.
//! - [`bandwidth`]: bytes sent to the terminal per new frame; synchronized
//!   draws.
//! - [`style_map`]: a text picture of a buffer's colours, for snapshots.
//!
//! The application on top: [`app`] (state, keys and clicks in, requests
//! out), [`keys`] (the one key table), [`layout`], [`panel`] and
//! [`charts`] (the screen), [`driver`] (the frame source's contract: two
//! channels), [`live`] (the runtime's tasks behind them), [`replay`] (a
//! recording behind them), [`terminal`] (raw mode, events, restore) and [`measure`]
//! (draw time and bytes per frame for `bench`). For the observer:
//! [`header_view`] (the frame's FITS header, its data in
//! [`fits_header`]), [`save`] (screen and frame
//! to files), [`centre`] (centre and zoom on the target) and
//! [`neighbour`] (a binary's separation).
//!
//! A frame is drawn in three steps, each reusable: [`stretch::LevelMap`]
//! (limits and stretch, once per frame), [`colormap::ColorLut`] (once per
//! colormap or theme change), and [`image_view::ImageView`] (per draw,
//! with a [`image_view::DotMemory`] carried across draws in a live view).
//! The image is shown as ds9 shows it, row 0 at the bottom, unless
//! [`image_view::Viewport::y_up`] is turned off.

pub mod app;
pub mod bandwidth;
pub mod centre;
pub mod charts;
pub mod colormap;
pub mod driver;
pub mod event_log;
pub mod fits_header;
pub mod header_view;
pub mod image_view;
pub mod keys;
pub mod layout;
pub mod live;
pub mod measure;
pub mod neighbour;
pub mod overlay;
pub mod panel;
pub mod replay;
pub mod save;
pub mod stretch;
pub mod style_map;
pub mod terminal;
pub mod theme;
