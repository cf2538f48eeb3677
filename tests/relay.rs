//! A UDP relay between the agent and the simulated vehicle that a test can
//! cut: a blackout of the autopilot link at a moment the test chooses (by
//! flight progress, not by a guessed simulated time), lasting real seconds
//! as the agent lives them.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use tokio::net::UdpSocket;

/// A running relay; dropped, it stops.
pub struct Relay {
    /// Where the agent connects (`udpout:` this).
    pub local_addr: SocketAddr,
    cut: Arc<AtomicBool>,
    dropped: Arc<AtomicU64>,
    tasks: Vec<tokio::task::JoinHandle<()>>,
}

impl Relay {
    /// Relays between an agent (whoever sends first) and `vehicle`.
    pub async fn start(vehicle: SocketAddr) -> Relay {
        let agent_side = Arc::new(UdpSocket::bind("127.0.0.1:0").await.unwrap());
        let vehicle_side = Arc::new(UdpSocket::bind("127.0.0.1:0").await.unwrap());
        vehicle_side.connect(vehicle).await.unwrap();
        let local_addr = agent_side.local_addr().unwrap();
        let cut = Arc::new(AtomicBool::new(false));
        let dropped = Arc::new(AtomicU64::new(0));
        let agent_addr = Arc::new(tokio::sync::Mutex::new(None::<SocketAddr>));
        let upstream = {
            let (from, to, cut, dropped, agent_addr) =
                (agent_side.clone(), vehicle_side.clone(), cut.clone(), dropped.clone(), agent_addr.clone());
            tokio::spawn(async move {
                let mut buffer = vec![0_u8; 65536];
                while let Ok((n, peer)) = from.recv_from(&mut buffer).await {
                    *agent_addr.lock().await = Some(peer);
                    if cut.load(Ordering::Relaxed) {
                        dropped.fetch_add(1, Ordering::Relaxed);
                    } else {
                        let _ = to.send(&buffer[..n]).await;
                    }
                }
            })
        };
        let downstream = {
            let (from, to, cut, dropped) = (vehicle_side, agent_side, cut.clone(), dropped.clone());
            tokio::spawn(async move {
                let mut buffer = vec![0_u8; 65536];
                while let Ok(n) = from.recv(&mut buffer).await {
                    let peer = *agent_addr.lock().await;
                    match peer {
                        Some(peer) if !cut.load(Ordering::Relaxed) => {
                            let _ = to.send_to(&buffer[..n], peer).await;
                        }
                        _ => {
                            dropped.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                }
            })
        };
        Relay { local_addr, cut, dropped, tasks: vec![upstream, downstream] }
    }

    /// Cuts (true) or restores (false) both directions.
    pub fn set_cut(&self, cut: bool) {
        self.cut.store(cut, Ordering::Relaxed);
    }

    /// Datagrams dropped while cut (or before the agent spoke).
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }
}

impl Drop for Relay {
    fn drop(&mut self) {
        for task in &self.tasks {
            task.abort();
        }
    }
}
