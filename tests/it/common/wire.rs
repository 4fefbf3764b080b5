//! The stage link at the wire, for the tests of the stage server: a tokio
//! runtime of two workers and a raw line client that can send what a
//! well-behaved client never would.

use smfcouple::runtime::protocol::{ErrorKind, Reply, Request};
use std::time::Duration;
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::net::TcpStream;

/// Deadline for a reply (or the end of the connection).
pub const REPLY_DEADLINE: Duration = Duration::from_secs(20);

pub fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap()
}

/// A raw line client.
pub struct Raw {
    pub rd: BufReader<tokio::net::tcp::OwnedReadHalf>,
    pub wr: tokio::net::tcp::OwnedWriteHalf,
}

impl Raw {
    pub async fn connect(addr: std::net::SocketAddr) -> Raw {
        let (rd, wr) = TcpStream::connect(addr).await.unwrap().into_split();
        Raw {
            rd: BufReader::new(rd),
            wr,
        }
    }

    /// Send one request; its reply.
    pub async fn send(&mut self, req: &Request) -> Reply {
        self.send_bytes(req.to_line().as_bytes()).await
    }

    /// Send raw bytes; the reply (the server must answer, not hang up).
    pub async fn send_bytes(&mut self, bytes: &[u8]) -> Reply {
        self.wr.write_all(bytes).await.unwrap();
        self.reply()
            .await
            .expect("a reply, not the connection closed")
    }

    /// The next reply, or `None` when the server closed the connection.
    pub async fn reply(&mut self) -> Option<Reply> {
        let mut line = String::new();
        let n = tokio::time::timeout(REPLY_DEADLINE, self.rd.read_line(&mut line))
            .await
            .expect("a reply or the end of the connection within the deadline")
            .unwrap_or(0);
        (n > 0).then(|| serde_json::from_str(line.trim_end()).unwrap())
    }

    /// Read until the server closes the connection (replies before it are
    /// returned).
    pub async fn until_closed(&mut self) -> Vec<Reply> {
        let mut got = Vec::new();
        while let Some(r) = self.reply().await {
            got.push(r);
            assert!(got.len() < 1000, "the connection is never closed");
        }
        got
    }
}

/// The error kind of a reply, if it is an error.
pub fn kind(r: &Reply) -> Option<ErrorKind> {
    match r {
        Reply::Error { kind, .. } => Some(*kind),
        _ => None,
    }
}
