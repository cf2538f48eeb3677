//! The connection options every vehicle command shares (`--connect`,
//! identity, signing) and opening a link and vehicle from them.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;

use anyhow::Context;
use clap::{Args, ValueEnum};

use crate::link::heartbeat::Identity;
use crate::link::signing::{SigningKey, SigningPolicy};
use crate::link::{Address, Link, LinkConfig};
use crate::vehicle::{Vehicle, VehicleConfig};

/// Who we say we are on the link.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Role {
    /// A ground station: system 255, component 190.
    Gcs,
    /// The companion computer on the vehicle: the vehicle's system id, component 191.
    Companion,
}

/// Connection options.
#[derive(Debug, Args)]
pub struct ConnectArgs {
    /// Link address: udpin:HOST:PORT, udpout:HOST:PORT, tcpin:HOST:PORT, tcpout:HOST:PORT or serial:PORT:BAUD.
    #[arg(long, value_name = "ADDR")]
    pub connect: String,
    /// Our role on the link.
    #[arg(long, value_enum, default_value = "gcs")]
    pub role: Role,
    /// The vehicle's system id (for `--role companion`).
    #[arg(long, default_value_t = 1)]
    pub system_id: u8,
    /// MAVLink 2 signing key file (32 bytes, 64 hex digits, or a passphrase line).
    #[arg(long, value_name = "FILE")]
    pub signing_key: Option<PathBuf>,
    /// With a signing key: reject unsigned frames.
    #[arg(long, requires = "signing_key")]
    pub require_signing: bool,
    /// Seconds to wait for the autopilot's heartbeat.
    #[arg(long, default_value_t = 10.0)]
    pub wait_s: f64,
}

impl ConnectArgs {
    /// The link configuration these options describe.
    pub fn link_config(&self) -> anyhow::Result<LinkConfig> {
        let address: Address = self.connect.parse()?;
        let identity = match self.role {
            Role::Gcs => Identity::ground_station(),
            Role::Companion => Identity::companion(self.system_id),
        };
        let mut config = LinkConfig::new(address, identity);
        if let Some(path) = &self.signing_key {
            let key = SigningKey::read(path)?;
            config.signing = Some(SigningPolicy { key, link_id: 0, require_signed: self.require_signing });
        }
        Ok(config)
    }

    /// Opens the link and waits for the autopilot.
    pub async fn vehicle(&self) -> anyhow::Result<Vehicle> {
        let link = Arc::new(Link::connect(self.link_config()?).await?);
        let vehicle = Vehicle::connect(link, Duration::from_secs_f64(self.wait_s), VehicleConfig::default())
            .await
            .with_context(|| format!("connecting to the vehicle on {}", self.connect))?;
        Ok(vehicle)
    }
}

/// A tokio runtime for one command (the CLI itself is synchronous).
pub fn runtime() -> anyhow::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread().enable_all().build().context("cannot start the async runtime")
}
