//! The Pusher Robot application (rapier2d). (Being built.)
