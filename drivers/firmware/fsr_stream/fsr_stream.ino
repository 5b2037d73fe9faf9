// FSR pad stream for dagrd: two FSRs (A0, A1), one NMEA-style line per sample:
//   $FSR,<seq>,<millis>,<ch0>,<ch1>*<XX>\r\n
// XX is the two-digit upper-case hex XOR of every byte between '$' and '*'.
// 115200 baud 8N1 carries 11520 bytes/s; a line is at most 36 bytes, so 250 samples/s
// (9 kB/s) leaves headroom while meeting the >= 200 samples/s the contact stop needs.

// Opening the port resets an Uno/Nano (DTR): the host must expect 1-2 s of silence, then seq 0.
const unsigned long PERIOD_US = 4000;  // 250 samples/s
unsigned long seq = 0;
unsigned long next_us;

void setup() {
  Serial.begin(115200);
  analogReference(DEFAULT);
  next_us = micros();
}

static void emit(unsigned long s, unsigned long ms, int a, int b) {
  char body[40];
  int n = snprintf(body, sizeof(body), "FSR,%lu,%lu,%d,%d", s, ms, a, b);
  unsigned char x = 0;
  for (int i = 0; i < n; i++) x ^= (unsigned char)body[i];
  char line[48];
  snprintf(line, sizeof(line), "$%s*%02X\r\n", body, x);
  Serial.write(line);
}

// The ADC has one sample-and-hold behind a multiplexer: right after switching channels it still
// holds part of the last channel's voltage (worse behind an FSR divider's high impedance), so
// the first conversion on a channel is thrown away. Four conversions of ~112 us fit the 4 ms.
static int read_channel(uint8_t pin) {
  analogRead(pin);
  return analogRead(pin);
}

void loop() {
  unsigned long now = micros();
  if ((long)(now - next_us) < 0) return;
  next_us += PERIOD_US;
  int a = read_channel(A0);
  int b = read_channel(A1);
  emit(seq++, millis(), a, b);
}
