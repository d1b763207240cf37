//! The connections every warpzone gRPC server accepts: [`incoming`] bounds how many are
//! open at once ([`MAX_CONNECTIONS`]) and backs off after a failed accept, and [`Counted`]
//! is the accepted socket that gives its slot back when it closes.

/// Pause after a failed accept (out of file descriptors, say) before the next one.
pub const ACCEPT_BACKOFF: std::time::Duration = std::time::Duration::from_millis(100);

/// Connections one server holds open at once; more wait in the kernel's backlog until one
/// closes. Each may buffer up to its HTTP/2 windows of unread request data, so without a
/// bound the number of clients alone would decide the server's memory.
pub const MAX_CONNECTIONS: usize = 4096;

/// An accepted connection that gives its slot back when it closes (see [`incoming`]).
#[derive(Debug)]
pub struct Counted {
    sock: tokio::net::TcpStream,
    _slot: tokio::sync::OwnedSemaphorePermit,
}

impl tokio::io::AsyncRead for Counted {
    fn poll_read(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &mut tokio::io::ReadBuf<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.sock).poll_read(cx, buf)
    }
}

impl tokio::io::AsyncWrite for Counted {
    fn poll_write(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        buf: &[u8],
    ) -> std::task::Poll<std::io::Result<usize>> {
        std::pin::Pin::new(&mut self.sock).poll_write(cx, buf)
    }
    fn poll_flush(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.sock).poll_flush(cx)
    }
    fn poll_shutdown(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<std::io::Result<()>> {
        std::pin::Pin::new(&mut self.sock).poll_shutdown(cx)
    }
    fn poll_write_vectored(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
        bufs: &[std::io::IoSlice<'_>],
    ) -> std::task::Poll<std::io::Result<usize>> {
        std::pin::Pin::new(&mut self.sock).poll_write_vectored(cx, bufs)
    }
    fn is_write_vectored(&self) -> bool {
        self.sock.is_write_vectored()
    }
}

impl tonic::transport::server::Connected for Counted {
    type ConnectInfo = <tokio::net::TcpStream as tonic::transport::server::Connected>::ConnectInfo;
    fn connect_info(&self) -> Self::ConnectInfo {
        self.sock.connect_info()
    }
}

/// The connections `listener` accepts, for `serve_with_incoming`, at most `max` open at
/// once (each holds a slot until it closes; [`MAX_CONNECTIONS`] is the servers' bound). A
/// failed accept (EMFILE when the process is out of file descriptors, ENOBUFS) is logged
/// and retried after [`ACCEPT_BACKOFF`] instead of at once, which would spin a core for as
/// long as the condition lasts; accepted sockets get TCP_NODELAY (the builder's own setting
/// does not reach sockets accepted here).
pub fn incoming(
    listener: tokio::net::TcpListener,
    max: usize,
) -> impl futures::Stream<Item = Result<Counted, std::io::Error>> {
    let slots = std::sync::Arc::new(tokio::sync::Semaphore::new(max));
    futures::stream::unfold((listener, slots), |(listener, slots)| async move {
        // Never closed, so acquiring only ever waits.
        let slot = slots.clone().acquire_owned().await.ok()?;
        loop {
            match listener.accept().await {
                Ok((sock, _)) => {
                    let _ = sock.set_nodelay(true);
                    let conn = Counted { sock, _slot: slot };
                    return Some((Ok(conn), (listener, slots)));
                }
                Err(e) => {
                    tracing::warn!(error = %e, "cannot accept a connection; retrying shortly");
                    tokio::time::sleep(ACCEPT_BACKOFF).await;
                }
            }
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn incoming_holds_at_most_max_connections_and_frees_a_slot_on_close() {
        use futures::StreamExt;
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let mut conns = Box::pin(incoming(listener, 2));
        let mut clients = Vec::new();
        for _ in 0..3 {
            clients.push(tokio::net::TcpStream::connect(addr).await.unwrap());
        }
        let first = conns.next().await.unwrap().unwrap();
        let _second = conns.next().await.unwrap().unwrap();
        // The third waits in the backlog while two are open...
        let third = conns.next();
        tokio::pin!(third);
        assert!(futures::poll!(&mut third).is_pending());
        tokio::task::yield_now().await;
        assert!(futures::poll!(&mut third).is_pending());
        // ...and is taken once one of them closes.
        drop(first);
        assert!(third.await.unwrap().is_ok());
    }
}
