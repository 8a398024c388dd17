/*
 * What the controller needs from the platform: a CAN (FD) port and a monotonic clock.
 * canio_linux.c implements it with SocketCAN raw sockets; on a microcontroller, implement these
 * five functions on the CAN peripheral's driver and a hardware timer (README.md, "Porting").
 */
#ifndef HIL_CANIO_H
#define HIL_CANIO_H

#include <stddef.h>
#include <stdint.h>

struct canio_frame {
    uint32_t id;    /* 11-bit (or 29-bit with is_ext) identifier */
    uint8_t len;    /* payload bytes: 0..8 classic, 0..64 FD */
    uint8_t is_fd;  /* FDF */
    uint8_t is_ext; /* 29-bit identifier */
    uint8_t is_rtr; /* remote frame */
    uint8_t data[64];
};

/*
 * Open interface `name` (e.g. "vcan0", "can0"); `fd`: receive and send CAN FD frames.
 * Returns a handle >= 0, or -1 with a one-line reason in err (naming the interface).
 */
int canio_open(const char *name, int fd, char *err, size_t err_len);

/* Wait up to timeout_ms (< 0: forever) for a frame: 1 got one, 0 timeout, < 0 -errno
 * (-EINTR: a signal came). */
int canio_recv(int h, struct canio_frame *f, int timeout_ms);

/* Send one frame (FD with bit-rate switch if `fd`). 0, or -errno. */
int canio_send(int h, uint32_t id, const uint8_t *data, uint8_t len, int fd);

void canio_close(int h);

/* Monotonic time, ns. */
uint64_t canio_now_ns(void);

#endif
