//! The fixed-wing UAV application (rapier3d + aerodynamics). (Being built.)
