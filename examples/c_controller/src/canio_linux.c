/*
 * canio on Linux: SocketCAN raw sockets (CAN_RAW, CAN_RAW_FD_FRAMES for CAN FD) and
 * CLOCK_MONOTONIC. The only Linux-specific file of the controller besides main.c.
 */
#define _POSIX_C_SOURCE 200809L
#define _DEFAULT_SOURCE

#include <errno.h>
#include <net/if.h>
#include <poll.h>
#include <stdio.h>
#include <string.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include <linux/can.h>
#include <linux/can/raw.h>

#include "canio.h"

int canio_open(const char *name, int fd, char *err, size_t err_len)
{
    struct sockaddr_can addr;
    struct ifreq ifr;
    int s, mtu_sock, on = 1;
    unsigned idx;
    if (strlen(name) == 0 || strlen(name) >= IFNAMSIZ) {
        snprintf(err, err_len, "--bus %s: not an interface name (1 to %d characters, e.g. vcan0)",
                 name, IFNAMSIZ - 1);
        return -1;
    }
    s = socket(PF_CAN, SOCK_RAW, CAN_RAW);
    if (s < 0) {
        snprintf(err, err_len,
                 "--bus %s: cannot open a SocketCAN socket (%s); this kernel has no CAN "
                 "(modprobe can-raw, or run in a guest: python -m canlink.uml)",
                 name, strerror(errno));
        return -1;
    }
    idx = if_nametoindex(name);
    if (idx == 0) {
        snprintf(err, err_len,
                 "--bus %s: no such interface (accepted: a SocketCAN interface that is up, e.g. "
                 "ip link add dev %s type vcan && ip link set up %s)",
                 name, name, name);
        close(s);
        return -1;
    }
    memset(&ifr, 0, sizeof(ifr));
    strncpy(ifr.ifr_name, name, IFNAMSIZ - 1);
    /* CAN sockets do not answer SIOCGIFMTU; an IP datagram socket does (for any interface) */
    mtu_sock = socket(AF_INET, SOCK_DGRAM, 0);
    if (mtu_sock >= 0 && ioctl(mtu_sock, SIOCGIFMTU, &ifr) == 0) {
        close(mtu_sock);
        if (fd && ifr.ifr_mtu != (int)CANFD_MTU) {
            snprintf(err, err_len,
                     "--bus %s: mtu %d, CAN FD (profile fd) needs %d (ip link set %s mtu 72), or "
                     "use --profile classic",
                     name, ifr.ifr_mtu, (int)CANFD_MTU, name);
            close(s);
            return -1;
        }
        if (ifr.ifr_mtu != (int)CAN_MTU && ifr.ifr_mtu != (int)CANFD_MTU) {
            snprintf(err, err_len, "--bus %s: mtu %d: not a CAN interface", name, ifr.ifr_mtu);
            close(s);
            return -1;
        }
    } else if (mtu_sock >= 0) {
        close(mtu_sock);
    }
    if (fd && setsockopt(s, SOL_CAN_RAW, CAN_RAW_FD_FRAMES, &on, sizeof(on)) != 0) {
        snprintf(err, err_len, "--bus %s: CAN FD frames not supported (%s)", name,
                 strerror(errno));
        close(s);
        return -1;
    }
    memset(&addr, 0, sizeof(addr));
    addr.can_family = AF_CAN;
    addr.can_ifindex = (int)idx;
    if (bind(s, (struct sockaddr *)&addr, sizeof(addr)) != 0) {
        snprintf(err, err_len, "--bus %s: cannot bind (%s)", name, strerror(errno));
        close(s);
        return -1;
    }
    return s;
}

int canio_recv(int h, struct canio_frame *f, int timeout_ms)
{
    struct canfd_frame fr;
    struct pollfd p;
    ssize_t n;
    int r;
    p.fd = h;
    p.events = POLLIN;
    p.revents = 0;
    r = poll(&p, 1, timeout_ms);
    if (r < 0) {
        return -errno;
    }
    if (r == 0) {
        return 0;
    }
    if (p.revents & (POLLERR | POLLHUP | POLLNVAL)) {
        int e = 0;
        socklen_t el = sizeof(e);
        getsockopt(h, SOL_SOCKET, SO_ERROR, &e, &el);
        return -(e ? e : EIO);
    }
    n = read(h, &fr, sizeof(fr));
    if (n < 0) {
        return errno == EAGAIN ? 0 : -errno;
    }
    if (n != (ssize_t)CAN_MTU && n != (ssize_t)CANFD_MTU) {
        return 0; /* not a CAN frame: ignore */
    }
    f->is_fd = n == (ssize_t)CANFD_MTU;
    f->is_ext = (fr.can_id & CAN_EFF_FLAG) != 0;
    f->is_rtr = (fr.can_id & (CAN_RTR_FLAG | CAN_ERR_FLAG)) != 0;
    f->id = fr.can_id & (f->is_ext ? CAN_EFF_MASK : CAN_SFF_MASK);
    f->len = fr.len > 64 ? 64 : fr.len;
    memcpy(f->data, fr.data, f->len);
    return 1;
}

int canio_send(int h, uint32_t id, const uint8_t *data, uint8_t len, int fd)
{
    ssize_t n;
    if (fd) {
        struct canfd_frame fr;
        memset(&fr, 0, sizeof(fr));
        fr.can_id = id & CAN_SFF_MASK;
        fr.len = len;
        fr.flags = CANFD_BRS;
#ifdef CANFD_FDF
        fr.flags |= CANFD_FDF;
#endif
        memcpy(fr.data, data, len);
        n = write(h, &fr, CANFD_MTU);
        return n == (ssize_t)CANFD_MTU ? 0 : (n < 0 ? -errno : -EIO);
    } else {
        struct can_frame fr;
        memset(&fr, 0, sizeof(fr));
        fr.can_id = id & CAN_SFF_MASK;
        fr.can_dlc = len;
        memcpy(fr.data, data, len);
        n = write(h, &fr, CAN_MTU);
        return n == (ssize_t)CAN_MTU ? 0 : (n < 0 ? -errno : -EIO);
    }
}

void canio_close(int h)
{
    close(h);
}

uint64_t canio_now_ns(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (uint64_t)t.tv_sec * 1000000000u + (uint64_t)t.tv_nsec;
}
