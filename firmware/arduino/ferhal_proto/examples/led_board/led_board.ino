// The ferhal LED board on an Arduino: expressions in over Serial, the colour shown on an RGB LED,
// a status message at start, on each change and every 5 s. The library is ferhal's protocol/c.
#include <Arduino.h>

#include <ferhal_proto.h>

static const int PIN_R = 9, PIN_G = 10, PIN_B = 11;
// firmware_mocks/led_board.toml: one colour per category (docs/PROTOCOL.md order)
static const uint8_t COLOURS[8][3] = {
    {0xff, 0xff, 0xff}, {0xff, 0xd7, 0x00}, {0x1e, 0x90, 0xff}, {0xff, 0x8c, 0x00},
    {0x8a, 0x2b, 0xe2}, {0x32, 0xcd, 0x32}, {0xff, 0x00, 0x00}, {0x8b, 0x45, 0x13},
};

static uint8_t rx_buf[512 + 2];  // messages up to 512 bytes
static ferhal_deframer rx;
static ferhal_message msg;
static uint8_t tx[128];
static uint32_t seq, shown, last_beat;
static int category = -1;

static void send_status(uint8_t state)
{
    static const char detail[] = "arduino led board";
    size_t n = 0;
    ferhal_message_init(&msg, FERHAL_KIND_STATUS);
    msg.seq = seq++;
    msg.stamp = (uint64_t)micros();
    msg.source = "ledboard";
    msg.source_len = 8;
    msg.u.status.state = state;
    msg.u.status.has_detail = 1;
    msg.u.status.detail = detail;
    msg.u.status.detail_len = sizeof detail - 1;
    if (ferhal_encode_framed(&msg, tx, sizeof tx, &n) == FERHAL_OK)
        Serial.write(tx, n);
}

void setup()
{
    Serial.begin(115200);
    pinMode(PIN_R, OUTPUT);
    pinMode(PIN_G, OUTPUT);
    pinMode(PIN_B, OUTPUT);
    ferhal_deframer_init(&rx, rx_buf, sizeof rx_buf);
    send_status(FERHAL_STATE_ONLINE);
    last_beat = millis();
}

void loop()
{
    while (Serial.available() > 0) {
        int rc = ferhal_deframer_push(&rx, (uint8_t)Serial.read(), &msg);
        if (rc < 0) {
            send_status(FERHAL_STATE_FAULT);  // rx.dropped, rx.err_crc, ... count the bad frames
        } else if (rc == 1 && msg.kind == FERHAL_KIND_EXPRESSION) {
            shown++;
            if ((int)msg.u.expr.category != category) {
                category = msg.u.expr.category;
                analogWrite(PIN_R, COLOURS[category][0]);
                analogWrite(PIN_G, COLOURS[category][1]);
                analogWrite(PIN_B, COLOURS[category][2]);
                send_status(FERHAL_STATE_ONLINE);
            }
        }
    }
    if (millis() - last_beat >= 5000u) {
        last_beat += 5000u;
        send_status(FERHAL_STATE_ONLINE);
    }
}
