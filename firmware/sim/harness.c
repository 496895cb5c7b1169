/*
 * simavr_harness: run the heater firmware (an .elf for the ATmega2560 at 16 MHz) under libsimavr,
 * with UART0 bridged to a pty and the SSR pins of firmware/thermorust_heaters/pins.h watched.
 *
 * usage: simavr_harness [--fast] [--seconds S] [--tick-ms M] firmware.elf
 *   --fast      run as fast as the simulator can (default: paced to real time by cycle count)
 *   --seconds   stop after S simulated seconds (default: run until killed or stdin closes)
 *   --tick-ms   print a T line every M simulated milliseconds (default 100; 0: never)
 *
 * stdout, one event per line, line buffered (times are simulated CPU cycles at 16 MHz):
 *   PTY <path>          the pty to open as the serial port (before anything else)
 *   READY               the simulation is running
 *   P <cycle> <mask>    heater pins changed; mask (hex) bit i = heater i driven high (DDR and PORT set)
 *   R <cycle>           the CPU was reset (the watchdog, in practice)
 *   T <cycle>           simulated-time tick
 *   U                   the pty was closed on request ('u' on stdin: a pulled USB cable)
 *   X <cycle> <why>     the harness stops
 * The harness exits when stdin reaches end of file (its parent went away) or on SIGTERM; a 'u'
 * on stdin closes the pty while the firmware runs on (the host then sees the port vanish).
 */
#define _GNU_SOURCE
#include <errno.h>
#include <fcntl.h>
#include <signal.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#include "avr_ioport.h"
#include "avr_uart.h"
#include "sim_avr.h"
#include "sim_elf.h"
#include "sim_irq.h"

#include "pins.h"

#define FREQ 16000000u
#define POLL_CYCLES 1600u     /* pins sampled every 100 us */
#define SERVICE_CYCLES 16000u /* pty and pacing every 1 ms */

typedef struct {
    char port;
    uint8_t bit;
} heater_pin_t;

#define HEATER_ENTRY(i, apin, port, bit) {(#port)[0], bit},
static const heater_pin_t heater_pins[] = {THR_HEATER_PINS(HEATER_ENTRY)};
#define N_HEATERS (sizeof(heater_pins) / sizeof(heater_pins[0]))

static int master_fd = -1, slave_keep_fd = -1;
static int xon = 1;
static uint8_t in_buf[4096];
static size_t in_len = 0, in_pos = 0;
static uint8_t out_buf[65536];
static size_t out_head = 0, out_tail = 0; /* ring: bytes from out_tail to out_head */
static volatile sig_atomic_t stop_requested = 0;

static void on_signal(int sig) {
    (void)sig;
    stop_requested = 1;
}

static void uart_out_hook(struct avr_irq_t* irq, uint32_t value, void* param) {
    (void)irq;
    (void)param;
    size_t next = (out_head + 1) % sizeof(out_buf);
    if (next == out_tail) return; /* host not reading for 64 kB: drop, as a full USB buffer would */
    out_buf[out_head] = (uint8_t)value;
    out_head = next;
}

static void uart_xon_hook(struct avr_irq_t* irq, uint32_t value, void* param) {
    (void)irq;
    (void)value;
    (void)param;
    xon = 1;
}

static void uart_xoff_hook(struct avr_irq_t* irq, uint32_t value, void* param) {
    (void)irq;
    (void)value;
    (void)param;
    xon = 0;
}

static void flush_output(void) {
    while (master_fd >= 0 && out_tail != out_head) {
        size_t end = out_head > out_tail ? out_head : sizeof(out_buf);
        ssize_t w = write(master_fd, out_buf + out_tail, end - out_tail);
        if (w <= 0) return;
        out_tail = (out_tail + (size_t)w) % sizeof(out_buf);
    }
}

static void service_pty(avr_irq_t* uart_in) {
    if (master_fd < 0) {
        out_tail = out_head;
        return;
    }
    if (in_pos == in_len) {
        ssize_t r = read(master_fd, in_buf, sizeof(in_buf));
        in_pos = 0;
        in_len = r > 0 ? (size_t)r : 0;
    }
    while (xon && in_pos < in_len) avr_raise_irq(uart_in, in_buf[in_pos++]);
    flush_output();
}

/* stdin: end of file stops the harness; a 'u' unplugs the pty (closes it, as a pulled USB cable). */
static int service_stdin(void) {
    char c[64];
    ssize_t r = read(STDIN_FILENO, c, sizeof(c));
    if (r == 0) return -1;
    for (ssize_t i = 0; i < r; i++)
        if (c[i] == 'u' && master_fd >= 0) {
            close(master_fd);
            if (slave_keep_fd >= 0) close(slave_keep_fd);
            master_fd = slave_keep_fd = -1;
            printf("U\n");
        }
    return 0;
}

static uint32_t heater_mask(avr_t* avr) {
    avr_ioport_state_t st[26];
    int have[26] = {0};
    uint32_t mask = 0;
    for (size_t i = 0; i < N_HEATERS; i++) {
        int p = heater_pins[i].port - 'A';
        if (!have[p]) {
            if (avr_ioctl(avr, AVR_IOCTL_IOPORT_GETSTATE(heater_pins[i].port), &st[p]) != 0) continue;
            have[p] = 1;
        }
        uint8_t b = (uint8_t)(1u << heater_pins[i].bit);
        if ((st[p].ddr & b) && (st[p].port & b)) mask |= 1u << i;
    }
    return mask;
}

static double now_s(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

int main(int argc, char** argv) {
    int fast = 0;
    double seconds = 0, tick_ms = 100;
    const char* elf = NULL;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--fast")) fast = 1;
        else if (!strcmp(argv[i], "--seconds") && i + 1 < argc) seconds = atof(argv[++i]);
        else if (!strcmp(argv[i], "--tick-ms") && i + 1 < argc) tick_ms = atof(argv[++i]);
        else if (argv[i][0] != '-') elf = argv[i];
        else {
            fprintf(stderr, "simavr_harness: unknown option %s\n", argv[i]);
            return 2;
        }
    }
    if (!elf) {
        fprintf(stderr, "usage: simavr_harness [--fast] [--seconds S] [--tick-ms M] firmware.elf\n");
        return 2;
    }
    setvbuf(stdout, NULL, _IOLBF, 0);
    signal(SIGTERM, on_signal);
    signal(SIGINT, on_signal);
    signal(SIGPIPE, SIG_IGN);

    elf_firmware_t fw;
    memset(&fw, 0, sizeof(fw));
    if (elf_read_firmware(elf, &fw) != 0) {
        fprintf(stderr, "simavr_harness: cannot read %s\n", elf);
        return 1;
    }
    strcpy(fw.mmcu, "atmega2560");
    fw.frequency = FREQ;
    avr_t* avr = avr_make_mcu_by_name(fw.mmcu);
    if (!avr) {
        fprintf(stderr, "simavr_harness: simavr has no atmega2560 core\n");
        return 1;
    }
    avr_init(avr);
    avr_load_firmware(avr, &fw);
    avr->frequency = FREQ;
    avr->log = LOG_ERROR;

    master_fd = posix_openpt(O_RDWR | O_NOCTTY);
    if (master_fd < 0 || grantpt(master_fd) != 0 || unlockpt(master_fd) != 0) {
        perror("simavr_harness: pty");
        return 1;
    }
    const char* slave = ptsname(master_fd);
    struct termios tio;
    tcgetattr(master_fd, &tio);
    cfmakeraw(&tio);
    tcsetattr(master_fd, TCSANOW, &tio);
    /* Hold the slave open so the pty survives the host closing and reopening the port. */
    slave_keep_fd = open(slave, O_RDWR | O_NOCTTY);
    fcntl(master_fd, F_SETFL, fcntl(master_fd, F_GETFL) | O_NONBLOCK);
    fcntl(STDIN_FILENO, F_SETFL, fcntl(STDIN_FILENO, F_GETFL) | O_NONBLOCK);

    uint32_t flags = 0;
    avr_ioctl(avr, AVR_IOCTL_UART_GET_FLAGS('0'), &flags);
    flags &= ~AVR_UART_FLAG_STDIO;
    avr_ioctl(avr, AVR_IOCTL_UART_SET_FLAGS('0'), &flags);
    avr_irq_t* uart_out = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUTPUT);
    avr_irq_t* uart_in = avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_INPUT);
    avr_irq_register_notify(uart_out, uart_out_hook, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XON), uart_xon_hook, NULL);
    avr_irq_register_notify(avr_io_getirq(avr, AVR_IOCTL_UART_GETIRQ('0'), UART_IRQ_OUT_XOFF), uart_xoff_hook, NULL);

    printf("PTY %s\n", slave);
    printf("READY\n");

    uint64_t tick_cycles = tick_ms > 0 ? (uint64_t)(tick_ms * FREQ / 1000.0) : 0;
    uint64_t stop_cycle = seconds > 0 ? (uint64_t)(seconds * FREQ) : 0;
    uint64_t next_poll = 0, next_service = 0, next_tick = tick_cycles;
    uint32_t mask = 0;
    avr_flashaddr_t last_pc = avr->pc;
    double wall0 = now_s();
    const char* why = "stopped";
    printf("P 0 %x\n", mask);

    for (;;) {
        int state = avr_run(avr);
        if (state == cpu_Done || state == cpu_Crashed) {
            why = state == cpu_Done ? "cpu-done" : "cpu-crashed";
            break;
        }
        uint64_t cyc = avr->cycle;
        if (avr->pc == 0 && last_pc != 0) {
            printf("R %llu\n", (unsigned long long)cyc);
            next_poll = 0;
        }
        last_pc = avr->pc;
        if (cyc < next_poll) continue;
        next_poll = cyc + POLL_CYCLES;
        uint32_t m = heater_mask(avr);
        if (m != mask) {
            mask = m;
            printf("P %llu %x\n", (unsigned long long)cyc, mask);
        }
        if (tick_cycles && cyc >= next_tick) {
            printf("T %llu\n", (unsigned long long)cyc);
            next_tick += tick_cycles;
        }
        if (cyc < next_service) continue;
        next_service = cyc + SERVICE_CYCLES;
        service_pty(uart_in);
        if (stop_requested || service_stdin() < 0) break;
        if (stop_cycle && cyc >= stop_cycle) {
            why = "seconds";
            break;
        }
        if (!fast) {
            double ahead = (double)cyc / FREQ - (now_s() - wall0);
            if (ahead > 0.0005) {
                struct timespec ts = {(time_t)ahead, (long)((ahead - (time_t)ahead) * 1e9)};
                nanosleep(&ts, NULL);
            }
        }
    }
    flush_output();
    printf("X %llu %s\n", (unsigned long long)avr->cycle, why);
    if (slave_keep_fd >= 0) close(slave_keep_fd);
    if (master_fd >= 0) close(master_fd);
    return 0;
}
