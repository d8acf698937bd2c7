"""Where results go: Zenoh publishing, MCAP recording and reading, message encoding."""
