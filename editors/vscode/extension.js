// The FPL extension: starts `fplc lsp` on stdio and hands .fpl documents to it.
// The settings `fplc.guaranteeLevel` and `fplc.asciiFormat` go to the server at start (initializationOptions)
// and on every change (workspace/didChangeConfiguration).
const vscode = require("vscode");
const { LanguageClient, TransportKind } = require("vscode-languageclient/node");

let client;

function activate(context) {
  const config = vscode.workspace.getConfiguration("fplc");
  const command = config.get("path", "fplc");
  const server = { command, args: ["lsp"], transport: TransportKind.stdio };
  client = new LanguageClient("fplc", "FPL (fplc lsp)", { run: server, debug: server }, {
    documentSelector: [{ language: "fpl" }],
    initializationOptions: {
      fplc: { guaranteeLevel: config.get("guaranteeLevel", 0.9), asciiFormat: config.get("asciiFormat", false) },
    },
    synchronize: { configurationSection: "fplc" },
  });
  context.subscriptions.push(client);
  return client.start();
}

function deactivate() {
  return client ? client.stop() : undefined;
}

module.exports = { activate, deactivate };
