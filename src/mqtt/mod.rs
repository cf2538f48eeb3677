//! The agent's MQTT link to the ground: state, telemetry, events and
//! results out; authenticated operator commands in.
