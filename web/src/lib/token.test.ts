import { describe, expect, it } from "vitest";

import { tokenQuery } from "./token";

describe("token in a WebSocket query", () => {
  it("sends URL-safe tokens as they are (the server compares the raw query value)", () => {
    expect(tokenQuery("3f9a0c")).toBe("3f9a0c");
    expect(tokenQuery("e2e-123.abc_~")).toBe("e2e-123.abc_~");
  });
  it("percent-encodes anything else rather than break the URL", () => {
    expect(tokenQuery("a b&c")).toBe("a%20b%26c");
  });
});
