procedure: tab_indented
tree:
	sequence:
	  - succeed
