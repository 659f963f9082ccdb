/* The floor under benchmarks/transports.py's udp row: the same loop in C.
 *
 *   cc -O2 -o udp_floor udp_floor.c
 *   udp_floor B PORT_A PORT_B DURATION RATE &   (the feeder: 3 datagrams of 120 bytes a period)
 *   udp_floor A PORT_A PORT_B DURATION RATE     (waits for the state, sends 2: prints us/period)
 *
 * A wakes when its state datagram (the third of a period) is in (poll on its one socket),
 * takes in what came and sends two datagrams back, as a drone node's thread does, without
 * any decoding, law or log. transports.py compiles and runs it when a C compiler is there.
 */
#include <arpa/inet.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <sys/resource.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

static double now(void) {
    struct timespec t;
    clock_gettime(CLOCK_REALTIME, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static double cpu(void) {
    struct rusage r;
    getrusage(RUSAGE_SELF, &r);
    return (double)(r.ru_utime.tv_sec + r.ru_stime.tv_sec) +
           1e-6 * (double)(r.ru_utime.tv_usec + r.ru_stime.tv_usec);
}

int main(int argc, char **argv) {
    if (argc != 6) {
        fprintf(stderr, "usage: udp_floor A|B PORT_A PORT_B DURATION RATE\n");
        return 2;
    }
    int feeder = argv[1][0] == 'B';
    int port_a = atoi(argv[2]), port_b = atoi(argv[3]);
    double duration = atof(argv[4]), rate = atof(argv[5]);
    int s = socket(AF_INET, SOCK_DGRAM, 0);
    struct sockaddr_in me = {0}, peer = {0};
    me.sin_family = peer.sin_family = AF_INET;
    me.sin_addr.s_addr = peer.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    me.sin_port = htons(feeder ? port_b : port_a);
    peer.sin_port = htons(feeder ? port_a : port_b);
    if (s < 0 || bind(s, (struct sockaddr *)&me, sizeof me) != 0) {
        perror("udp_floor: bind");
        return 1;
    }
    char msg[120] = {0}, buf[2048];
    if (feeder) { /* as transports.py's feeder: starts 1 s late, runs 3 s past the end */
        usleep(1000000);
        double t0 = now();
        for (long k = 1; now() - t0 < duration + 3.0; k++) {
            double at = t0 + (double)k / rate, left = at - now();
            if (left > 0) usleep((useconds_t)(left * 1e6));
            for (int i = 0; i < 3; i++) {
                msg[0] = (char)i; /* 2: the state */
                sendto(s, msg, sizeof msg, 0, (struct sockaddr *)&peer, sizeof peer);
            }
            while (recv(s, buf, sizeof buf, MSG_DONTWAIT) > 0) {
            }
        }
        return 0;
    }
    usleep(1500000); /* as transports.py's _measure */
    double c0 = cpu(), t0 = now();
    long periods = 0;
    while (now() - t0 < duration) {
        int state = 0;
        while (!state) {
            struct pollfd p = {s, POLLIN, 0};
            poll(&p, 1, 20);
            while (recv(s, buf, sizeof buf, MSG_DONTWAIT) > 0) {
                state |= buf[0] == 2;
            }
        }
        for (int i = 0; i < 2; i++) {
            sendto(s, msg, sizeof msg, 0, (struct sockaddr *)&peer, sizeof peer);
        }
        periods++;
    }
    printf("{\"us\": %.3f, \"periods\": %ld}\n", (cpu() - c0) / (double)periods * 1e6, periods);
    return 0;
}
