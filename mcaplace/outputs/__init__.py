"""What builds and publishes the method's outputs on top of the file layer (mcaplace.io): the match and
report channels (channels), the Foxglove layouts (layouts), the live WebSocket server (live_server), the
model file (modelfile) and the matches' arrays (scores)."""
