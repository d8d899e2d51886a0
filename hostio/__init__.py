"""What the host's operating system gives both programs, kept out of `protocol` (which holds
bytes and values only): a Linux timerfd for loops that must wake on time, and the free ports
and controller addresses of this machine."""
