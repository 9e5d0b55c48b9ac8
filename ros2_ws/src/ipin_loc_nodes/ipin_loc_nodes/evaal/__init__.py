"""The EvaalAPI of the IPIN competitions: protocol, HTTP client, a faithful test server, and
the live source that runs the node graph against a server (`ipin-loc evaal`)."""
