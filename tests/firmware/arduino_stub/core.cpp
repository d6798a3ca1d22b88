// The stub core: a serial port that reads bytes from a fixed buffer and counts what is written,
// and main() calling setup() once and loop() a few times.
#include "Arduino.h"

HardwareSerial Serial;
static volatile unsigned long now;
static const uint8_t input[] = {0x00};
static size_t pos;
volatile size_t written;

void HardwareSerial::begin(unsigned long) {}
int HardwareSerial::available() { return pos < sizeof input ? 1 : 0; }
int HardwareSerial::read() { return pos < sizeof input ? input[pos++] : -1; }
size_t HardwareSerial::write(const uint8_t *, size_t n) { written += n; return n; }
unsigned long millis() { return now++; }
unsigned long micros() { return now * 1000u; }
void pinMode(int, int) {}
void analogWrite(int, int) {}

void setup();
void loop();

int main()
{
    setup();
    for (int i = 0; i < 10; i++)
        loop();
    return 0;
}
