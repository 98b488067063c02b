//! The app's integration tests, in one binary (each test binary links all of Bevy's rendering): the
//! simulation thread without a window, and the window itself under Xvfb.

mod live;
mod smoke;
