// Ref: docs/harness.md (the harness: event rules, time base, the C interface).
// Ref: TIA/EIA-232 asynchronous framing as UARTs use it: idle high, start bit low, 8 data
// Ref:   bits LSB first, stop bit high (8N1); a receiver samples each bit in its middle and
// Ref:   flags a framing error when the stop bit reads low.
//
// A compiled harness around a Verilated top (class Vmodel): the clock runs here, and
// control returns to Python (odoscope.sim.rtl_harness, through ctypes) only at events: a
// NAND output change, a byte decoded on a watched UART output, a change of the armed
// probe, or a deadline. Per clock the cost is two evals (one per half clock), the UART
// line drivers and receivers, the encoder step feeder, the fault strobes and the change
// detection.
//
// Time base: `cycle` counts rising clock edges since the start. After run() returns with
// cycle c the model shows its state after edge c, at time c / clock_hz. The inputs set
// for edge c + 1 (sources, step feeder, strobes, whatever Python set) are applied at the
// falling edge between, time c + 0.5 cycles: a UART source's level for edge c + 1 is its
// line level at time c + 0.5. All UART times are in cycles (double).
//
// Compile-time options (-D, chosen by the Python builder from the top's ports):
//   HAS_STEPS        steps_valid/steps_ready/steps_payload/steps_period, enc_glitch/enc_illegal
//   HAS_ODOMETERS    odo_a/odo_b inputs (odoscope_top)
//   HAS_ARMED        the armed probe output
//   HAS_IMU_SAMPLES  imu_sample_valid/imu_sample_payload probe outputs
//   N_ODOMETERS, IMU_SAMPLE_WIDTH, STEPS_PAYLOAD_WIDTH
// harness_ports.h (generated) lists every port: HARNESS_PORTS(X) with X(name, dir, width).

#include <cmath>
#include <cstdint>
#include <cstring>
#include <deque>
#include <memory>
#include <vector>

#include "Vmodel.h"
#include "verilated.h"
#include "harness_ports.h"

#ifndef N_ODOMETERS
#define N_ODOMETERS 1
#endif

namespace {

constexpr uint64_t NEVER = UINT64_MAX;

enum EventFlag : uint32_t {
    EV_NAND = 1u << 0,
    EV_UART_IMU = 1u << 1,
    EV_UART_LINK = 1u << 2,
    EV_ARMED = 1u << 3,
    EV_DEADLINE = 1u << 4,
};

// ---------------------------------------------------------------- port words

template <class T>
inline void get_words(const T& port, uint32_t* w, int nwords) {
    uint64_t v = static_cast<uint64_t>(port);
    w[0] = static_cast<uint32_t>(v);
    if (nwords > 1) w[1] = static_cast<uint32_t>(v >> 32);
}
template <std::size_t N>
inline void get_words(const VlWide<N>& port, uint32_t* w, int nwords) {
    for (int i = 0; i < nwords; ++i) w[i] = port[i];
}
template <class T>
inline void set_words(T& port, const uint32_t* w, int nwords, int width) {
    uint64_t v = w[0];
    if (nwords > 1) v |= static_cast<uint64_t>(w[1]) << 32;
    if (width < 64) v &= (uint64_t(1) << width) - 1;
    port = static_cast<T>(v);
}
template <std::size_t N>
inline void set_words(VlWide<N>& port, const uint32_t* w, int nwords, int width) {
    for (int i = 0; i < nwords; ++i) port[i] = w[i];
    if (width % 32) port[nwords - 1] &= (uint32_t(1) << (width % 32)) - 1;
}

struct PortInfo {
    const char* name;
    int dir;  // 0 input, 1 output
    int width;
    void (*get)(Vmodel*, uint32_t*);
    void (*set)(Vmodel*, const uint32_t*);
};

#define NWORDS(width) (((width) + 31) / 32)
#define PORT_ENTRY(name, dir, width)                                                   \
    {#name, dir, width,                                                                \
     [](Vmodel* m, uint32_t* w) { get_words(m->name, w, NWORDS(width)); },             \
     [](Vmodel* m, const uint32_t* w) { set_words(m->name, w, NWORDS(width), width); }},
const PortInfo PORTS[] = {HARNESS_PORTS(PORT_ENTRY)};
constexpr int N_PORTS = sizeof(PORTS) / sizeof(PORTS[0]);

// ---------------------------------------------------------------- UART source

struct Send {
    std::vector<uint8_t> bytes;
    double start;  // cycles: not before
    double bit;    // cycles per bit
};

struct Source {
    std::deque<Send> queue;
    bool active = false;
    Send cur;
    double cur_start = 0;  // actual start of cur
    double free_at = 0;    // end of the last stop bit sent
    uint8_t level = 1;
    uint64_t next_cycle = NEVER;  // recompute the level at this cycle

    bool idle() const { return !active && queue.empty(); }

    // The level at time t = cycle + 0.5 and the next cycle at which it may change.
    void update(uint64_t cycle) {
        const double t = static_cast<double>(cycle) + 0.5;
        for (;;) {
            if (!active) {
                if (queue.empty()) {
                    level = 1;
                    next_cycle = NEVER;
                    return;
                }
                cur = std::move(queue.front());
                queue.pop_front();
                active = true;
                cur_start = cur.start > free_at ? cur.start : free_at;
            }
            if (t < cur_start) {
                level = 1;
                next_cycle = static_cast<uint64_t>(std::ceil(cur_start - 0.5));
                if (next_cycle <= cycle) next_cycle = cycle + 1;
                return;
            }
            const uint64_t i = static_cast<uint64_t>(std::floor((t - cur_start) / cur.bit));
            const uint64_t frame = i / 10;
            if (frame >= cur.bytes.size()) {
                free_at = cur_start + static_cast<double>(cur.bytes.size() * 10) * cur.bit;
                active = false;
                continue;
            }
            const unsigned k = static_cast<unsigned>(i % 10);
            level = k == 0 ? 0 : k == 9 ? 1 : (cur.bytes[frame] >> (k - 1)) & 1;
            const double boundary = cur_start + static_cast<double>(i + 1) * cur.bit;
            next_cycle = static_cast<uint64_t>(std::ceil(boundary - 0.5));
            if (next_cycle <= cycle) next_cycle = cycle + 1;
            return;
        }
    }
};

// ---------------------------------------------------------------- UART sink

struct RxByte {
    double t;  // cycles: the middle of its stop bit
    uint8_t value;
    uint8_t framing_error;
};

struct Sink {
    double bit = 0;  // cycles per bit; 0: not watched
    bool events = true;
    uint8_t prev = 1;
    bool receiving = false;
    uint64_t start = 0;
    unsigned k = 0;
    uint64_t target = 0;
    unsigned value = 0;
    uint64_t glitches = 0;
    uint64_t framing_errors = 0;
    std::vector<RxByte> bytes;

    uint64_t target_of(unsigned bit_index) const {
        return start + static_cast<uint64_t>(std::floor((bit_index + 0.5) * bit));
    }

    // After edge `cycle` the line shows `level`; true when a byte completed.
    inline bool sample(uint64_t cycle, uint8_t level) {
        if (!receiving) {
            if (bit > 0 && prev && !level) {
                receiving = true;
                start = cycle;
                k = 0;
                value = 0;
                target = target_of(0);
            }
            prev = level;
            return false;
        }
        prev = level;
        if (cycle < target) return false;
        if (k == 0) {
            if (level) {  // a glitch, not a start bit
                ++glitches;
                receiving = false;
                return false;
            }
        } else if (k <= 8) {
            value |= static_cast<unsigned>(level) << (k - 1);
        } else {
            receiving = false;
            if (!level) ++framing_errors;
            bytes.push_back({static_cast<double>(start) + 9.5 * bit,
                             static_cast<uint8_t>(value), static_cast<uint8_t>(!level)});
            return true;
        }
        ++k;
        target = target_of(k);
        return false;
    }
};

// ---------------------------------------------------------------- steps and strobes

struct StepBlock {
    std::vector<int16_t> counts;  // k x N_ODOMETERS
    uint32_t period;
    uint64_t first_cycle;
    size_t next = 0;
};

struct Strobe {
    uint64_t at;
    int which;  // 0 glitch, 1 illegal
    int odometer;
};

}  // namespace

struct Harness {
    std::unique_ptr<VerilatedContext> ctx;
    std::unique_ptr<Vmodel> m;
    uint64_t cycle = 0;
    Source src[2];  // 0: imu_rx, 1: uart_rx
    Sink sink[2];   // 0: imu_tx, 1: uart_tx
    uint32_t nand_last = 0;
    uint8_t armed_last = 0;
    // steps
    std::deque<StepBlock> blocks;
    uint64_t steps_wait = NEVER;  // present the head block's step from this cycle
    bool steps_presented = false;
    uint64_t steps_taken = 0;
    // strobes, sorted by cycle (insertion keeps order)
    std::deque<Strobe> strobes;
    uint64_t strobe_next = NEVER;
    bool strobe_active = false;
    // IMU sample log
    std::vector<uint64_t> beat_cycles;
    std::vector<uint32_t> beat_words;

    inline uint32_t nand_now() const {
        const uint32_t oe = m->nand_io_oe & 1;
        return (m->nand_ce_n & 1) | (m->nand_cle & 1) << 1 | (m->nand_ale & 1) << 2 |
               (m->nand_we_n & 1) << 3 | (m->nand_re_n & 1) << 4 | (m->nand_wp_n & 1) << 5 |
               oe << 6 | (oe ? (static_cast<uint32_t>(m->nand_io_o) & 0xFF) << 8 : 0);
    }

#ifdef HAS_STEPS
    void present_steps() {
        while (!blocks.empty() && blocks.front().next * N_ODOMETERS >= blocks.front().counts.size())
            blocks.pop_front();
        if (blocks.empty()) {
            m->steps_valid = 0;
            steps_presented = false;
            steps_wait = NEVER;
            return;
        }
        StepBlock& b = blocks.front();
        if (cycle < b.first_cycle) {
            m->steps_valid = 0;
            steps_presented = false;
            steps_wait = b.first_cycle;
            return;
        }
        uint32_t w[NWORDS(STEPS_PAYLOAD_WIDTH)] = {0};
        for (int i = 0; i < N_ODOMETERS; ++i) {
            const uint32_t v = static_cast<uint16_t>(b.counts[b.next * N_ODOMETERS + i]);
            w[(16 * i) / 32] |= v << ((16 * i) % 32);
        }
        set_words(m->steps_payload, w, NWORDS(STEPS_PAYLOAD_WIDTH), STEPS_PAYLOAD_WIDTH);
        m->steps_period = b.period;
        m->steps_valid = 1;
        steps_presented = true;
        steps_wait = NEVER;
    }
#endif

    void apply_strobes() {
#ifdef HAS_STEPS
        if (strobe_active) {  // a strobe lasts one cycle
            m->enc_glitch = 0;
            m->enc_illegal = 0;
            strobe_active = false;
        }
        while (!strobes.empty() && strobes.front().at <= cycle) {
            const Strobe s = strobes.front();
            strobes.pop_front();
            if (s.at < cycle) continue;  // too late to play
            if (s.which == 0)
                m->enc_glitch = m->enc_glitch | (1u << s.odometer);
            else
                m->enc_illegal = m->enc_illegal | (1u << s.odometer);
            strobe_active = true;
        }
        strobe_next = strobes.empty() ? NEVER : strobes.front().at;
        if (strobe_active && strobe_next > cycle + 1) strobe_next = cycle + 1;
#endif
    }

    // One clock: inputs for edge cycle + 1, falling edge, rising edge, outputs. Returns
    // the event flags of this clock (not including NAND/ARMED, compared by the caller).
    inline uint32_t clock() {
        uint32_t flags = 0;
        if (cycle >= src[0].next_cycle) {
            src[0].update(cycle);
            m->imu_rx = src[0].level;
        }
        if (cycle >= src[1].next_cycle) {
            src[1].update(cycle);
            m->uart_rx = src[1].level;
        }
#ifdef HAS_STEPS
        if (cycle >= steps_wait) present_steps();
        if (cycle >= strobe_next) apply_strobes();
#endif
        m->clk = 0;
        m->eval();
#ifdef HAS_STEPS
        const bool take = steps_presented && m->steps_ready;
#endif
#ifdef HAS_IMU_SAMPLES
        if (m->imu_sample_valid) {
            uint32_t w[NWORDS(IMU_SAMPLE_WIDTH)];
            get_words(m->imu_sample_payload, w, NWORDS(IMU_SAMPLE_WIDTH));
            beat_cycles.push_back(cycle);
            beat_words.insert(beat_words.end(), w, w + NWORDS(IMU_SAMPLE_WIDTH));
        }
#endif
        m->clk = 1;
        m->eval();
        ++cycle;
#ifdef HAS_STEPS
        if (take) {
            ++blocks.front().next;
            ++steps_taken;
            present_steps();
        }
#endif
        if (sink[0].sample(cycle, m->imu_tx & 1) && sink[0].events) flags |= EV_UART_IMU;
        if (sink[1].sample(cycle, m->uart_tx & 1) && sink[1].events) flags |= EV_UART_LINK;
        return flags;
    }

    uint32_t run(uint64_t until) {
        uint32_t flags = 0;
        for (;;) {
            if (nand_now() != nand_last) flags |= EV_NAND;
#ifdef HAS_ARMED
            if ((m->armed & 1) != armed_last) flags |= EV_ARMED;
#endif
            if (flags) break;
            if (cycle >= until) {
                flags |= EV_DEADLINE;
                break;
            }
            flags |= clock();
        }
        nand_last = nand_now();
#ifdef HAS_ARMED
        armed_last = m->armed & 1;
#endif
        return flags;
    }
};

extern "C" {

int h_features() {
    int f = 0;
#ifdef HAS_STEPS
    f |= 1;
#endif
#ifdef HAS_ODOMETERS
    f |= 2;
#endif
#ifdef HAS_ARMED
    f |= 4;
#endif
#ifdef HAS_IMU_SAMPLES
    f |= 8;
#endif
    return f;
}

int h_n_odometers() { return N_ODOMETERS; }

int h_imu_sample_words() {
#ifdef HAS_IMU_SAMPLES
    return NWORDS(IMU_SAMPLE_WIDTH);
#else
    return 0;
#endif
}

Harness* h_new() {
    auto* h = new Harness;
    h->ctx = std::make_unique<VerilatedContext>();
    h->m = std::make_unique<Vmodel>(h->ctx.get(), "top");
    Vmodel* m = h->m.get();
    m->clk = 1;
    m->rst = 0;
    m->imu_rx = 1;
    m->uart_rx = 1;
    m->nand_rb_n = 1;
    m->nand_io_i = 0;
#ifdef HAS_STEPS
    m->steps_valid = 0;
    m->steps_period = 0;
    m->enc_glitch = 0;
    m->enc_illegal = 0;
#endif
#ifdef HAS_ODOMETERS
    m->odo_a = 0;
    m->odo_b = 0;
#endif
    m->eval();
    h->nand_last = h->nand_now();
#ifdef HAS_ARMED
    h->armed_last = m->armed & 1;
#endif
    h->sink[0].prev = m->imu_tx & 1;
    h->sink[1].prev = m->uart_tx & 1;
    return h;
}

void h_free(Harness* h) {
    if (!h) return;
    h->m->final();
    delete h;
}

uint64_t h_cycle(Harness* h) { return h->cycle; }

void h_reset(Harness* h, uint64_t cycles) {
    h->m->rst = 1;
    for (uint64_t i = 0; i < cycles; ++i) h->clock();
    h->m->rst = 0;
}

uint32_t h_run(Harness* h, uint64_t until) { return h->run(until); }

// Idle clocks without the harness's per-clock work: the cost of the model alone.
void h_bare_loop(Harness* h, uint64_t n) {
    Vmodel* m = h->m.get();
    for (uint64_t i = 0; i < n; ++i) {
        m->clk = 0;
        m->eval();
        m->clk = 1;
        m->eval();
    }
    h->cycle += n;
}

// ce_n, cle, ale, we_n, re_n, wp_n, io (-1 when io_oe is low)
void h_nand_outputs(Harness* h, int32_t* out) {
    Vmodel* m = h->m.get();
    out[0] = m->nand_ce_n & 1;
    out[1] = m->nand_cle & 1;
    out[2] = m->nand_ale & 1;
    out[3] = m->nand_we_n & 1;
    out[4] = m->nand_re_n & 1;
    out[5] = m->nand_wp_n & 1;
    out[6] = (m->nand_io_oe & 1) ? static_cast<int32_t>(m->nand_io_o & 0xFF) : -1;
}

void h_set_nand_inputs(Harness* h, uint32_t io_i, uint32_t rb_n) {
    h->m->nand_io_i = io_i & 0xFF;
    h->m->nand_rb_n = rb_n & 1;
}

void h_send(Harness* h, int line, const uint8_t* data, int64_t n, double start_cycle,
            double bit_cycles) {
    Source& s = h->src[line];
    const double now = static_cast<double>(h->cycle);  // a start in the past: now
    s.queue.push_back({std::vector<uint8_t>(data, data + n),
                       start_cycle > now ? start_cycle : now, bit_cycles});
    if (s.next_cycle == NEVER || s.next_cycle > h->cycle) s.next_cycle = h->cycle;
}

int h_line_idle(Harness* h, int line) { return h->src[line].idle(); }

void h_set_rx(Harness* h, int line, double bit_cycles, int events) {
    Sink& s = h->sink[line];
    if (bit_cycles != s.bit) s.receiving = false;
    s.bit = bit_cycles;
    s.events = events != 0;
}

int64_t h_rx_count(Harness* h, int line) {
    return static_cast<int64_t>(h->sink[line].bytes.size());
}

int64_t h_take_bytes(Harness* h, int line, uint8_t* values, uint8_t* framing, double* times,
                     int64_t max) {
    std::vector<RxByte>& b = h->sink[line].bytes;
    const int64_t n = static_cast<int64_t>(b.size()) < max ? static_cast<int64_t>(b.size()) : max;
    for (int64_t i = 0; i < n; ++i) {
        values[i] = b[i].value;
        framing[i] = b[i].framing_error;
        times[i] = b[i].t;
    }
    b.erase(b.begin(), b.begin() + n);
    return n;
}

void h_rx_counters(Harness* h, int line, uint64_t* out) {
    out[0] = h->sink[line].framing_errors;
    out[1] = h->sink[line].glitches;
}

int h_load_steps(Harness* h, const int16_t* counts, int64_t k, uint32_t period,
                 uint64_t first_cycle) {
#ifdef HAS_STEPS
    StepBlock b;
    b.counts.assign(counts, counts + k * N_ODOMETERS);
    b.period = period;
    b.first_cycle = first_cycle;
    h->blocks.push_back(std::move(b));
    if (!h->steps_presented) h->present_steps();
    return 0;
#else
    (void)h; (void)counts; (void)k; (void)period; (void)first_cycle;
    return -1;
#endif
}

uint64_t h_steps_left(Harness* h) {
    uint64_t left = 0;
    for (const StepBlock& b : h->blocks) left += b.counts.size() / N_ODOMETERS - b.next;
    return left;
}

uint64_t h_steps_taken(Harness* h) { return h->steps_taken; }

int h_strobe(Harness* h, int which, int odometer, uint64_t at_cycle) {
#ifdef HAS_STEPS
    if (at_cycle < h->cycle) return -1;
    auto it = h->strobes.begin();
    while (it != h->strobes.end() && it->at <= at_cycle) ++it;
    h->strobes.insert(it, Strobe{at_cycle, which, odometer});
    if (h->strobes.front().at < h->strobe_next) h->strobe_next = h->strobes.front().at;
    return 0;
#else
    (void)h; (void)which; (void)odometer; (void)at_cycle;
    return -1;
#endif
}

int64_t h_beat_count(Harness* h) { return static_cast<int64_t>(h->beat_cycles.size()); }

int64_t h_take_beats(Harness* h, uint64_t* cycles, uint32_t* words, int64_t max) {
    const int64_t have = static_cast<int64_t>(h->beat_cycles.size());
    const int64_t n = have < max ? have : max;
    const int64_t nw = h_imu_sample_words();
    if (n == 0) return 0;
    std::memcpy(cycles, h->beat_cycles.data(), n * sizeof(uint64_t));
    std::memcpy(words, h->beat_words.data(), n * nw * sizeof(uint32_t));
    h->beat_cycles.erase(h->beat_cycles.begin(), h->beat_cycles.begin() + n);
    h->beat_words.erase(h->beat_words.begin(), h->beat_words.begin() + n * nw);
    return n;
}

int h_port_count() { return N_PORTS; }
const char* h_port_name(int i) { return PORTS[i].name; }
int h_port_dir(int i) { return PORTS[i].dir; }
int h_port_width(int i) { return PORTS[i].width; }
void h_get(Harness* h, int i, uint32_t* words) { PORTS[i].get(h->m.get(), words); }
void h_set(Harness* h, int i, const uint32_t* words) { PORTS[i].set(h->m.get(), words); }

}  // extern "C"
